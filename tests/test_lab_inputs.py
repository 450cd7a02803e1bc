"""fltve_lab.lab.inputs on a bare viser server: each kind of control accepts exactly what it
offers, and the in-flight bookkeeping that keeps the display from overwriting a change."""

from __future__ import annotations

import math

import pytest
import viser
from viser import _messages
from doubles import deliver

from fltve_lab.lab.inputs import IN_FLIGHT_S, MAX_TEXT_CHARS, ClientInputs, InputRefused, check_value
from fltve_lab.lab.security import HardeningError


def refused(handle, value) -> str:
    with pytest.raises(InputRefused) as info:
        check_value(handle, value)
    return str(info.value)


def test_sliders_and_numbers_take_their_range_on_their_grid(server):
    slider = server.gui.add_slider("s", 0.5, 300.0, 0.5, 10.0)
    assert check_value(slider, 12.5) == 12.5 and isinstance(check_value(slider, 12), float)
    assert check_value(slider, 0.1 + 0.2 + 0.2) == pytest.approx(0.5)  # the client's float rounding
    assert refused(slider, 12.3) == "'s': 12.3 is not a multiple of its step 0.5 from 0.5"
    assert refused(slider, 300.5) == "'s': 300.5 is outside [0.5, 300]"
    assert refused(slider, math.inf) == "'s': inf is not a finite number"
    assert refused(slider, True) == "'s': expected a number, got True"
    seed = server.gui.add_number("seed", 0, min=0, max=2**31 - 1, step=1)
    assert check_value(seed, 7.0) == 7 and isinstance(check_value(seed, 7.0), int)
    assert refused(seed, 7.5) == "'seed': 7.5 is not a multiple of its step 1 from 0"
    free = server.gui.add_number("free", 0.0)  # no min or max: any finite number on its step
    assert check_value(free, -1e6) == -1e6


def test_choices_booleans_texts_and_buttons(server):
    dropdown = server.gui.add_dropdown("d", ("a", "b"), initial_value="a")
    assert check_value(dropdown, "b") == "b"
    assert refused(dropdown, "c") == "'d': 'c' is not one of its options (a, b)"
    assert refused(dropdown, "x" * 5000).startswith(f"'d': a text of 5000 characters (at most {MAX_TEXT_CHARS})")
    group = server.gui.add_button_group("g", ("Play", "Pause"))
    assert check_value(group, "Pause") == "Pause" and refused(group, 1).startswith("'g': 1 is not one of")
    checkbox = server.gui.add_checkbox("c", True)
    assert check_value(checkbox, False) is False
    assert refused(checkbox, 0) == "'c': expected true or false, got 0"
    text = server.gui.add_text("t", "hi")
    assert check_value(text, "hello") == "hello" and refused(text, 5) == "'t': expected a text, got 5"
    button = server.gui.add_button("b")
    assert check_value(button, True) is True and refused(button, False) == "'b': a button press is true, got False"


def test_vectors_and_colours(server):
    vector = server.gui.add_vector3("v", (0.0, 0.0, 0.0), min=(-1.0, -1.0, -1.0), max=(1.0, 1.0, 1.0), step=0.25)
    assert check_value(vector, [0.25, -1, 1.0]) == (0.25, -1.0, 1.0)
    assert refused(vector, [0.3, 0, 0]) == "'v': 0.3 is not a multiple of its step 0.25 from -1"
    assert refused(vector, [0, 0]) == "'v': expected 3 numbers, got [0, 0]"
    rgb = server.gui.add_rgb("rgb", (10, 20, 30))
    assert check_value(rgb, [255, 0, 1]) == (255, 0, 1)
    assert refused(rgb, [256, 0, 0]) == "'rgb': expected 3 integers in 0–255, got [256, 0, 0]"


def test_in_flight_until_settled_or_expired(server):
    now = [100.0]
    inputs = ClientInputs(server, clock=lambda: now[0]).install()
    slider = server.gui.add_slider("s", 0.0, 10.0, 1.0, 5.0)
    slider.on_update(lambda _: None)
    inputs.watch(slider)
    server.get_clients = lambda: {7: object()}  # a connected client, as viser counts them

    def arrive(value) -> None:
        deliver(server, inputs, slider, 7, value)

    arrive(6.0)
    assert inputs.in_flight(slider) and slider.value == 6.0
    inputs.settled(slider)
    assert not inputs.in_flight(slider)
    arrive(6.0)  # unchanged: viser runs no callback, so nothing is in flight
    assert not inputs.in_flight(slider)
    arrive(7.0)  # a callback that never runs (its client left) cannot freeze the control
    assert inputs.in_flight(slider)
    now[0] += IN_FLIGHT_S
    assert not inputs.in_flight(slider)


def test_install_fails_loudly_when_viser_moved_its_handler(server):
    server._websock_server.unregister_handler(_messages.GuiUpdateMessage)
    with pytest.raises(HardeningError, match=r"no longer handles GuiUpdateMessage in GuiApi\._handle_gui_updates"):
        ClientInputs(server).install()
