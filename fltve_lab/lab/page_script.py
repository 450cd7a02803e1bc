"""Accessible names for viser's sliders and tooltips that close on a click.

viser 1.1.1's client (``viser/client/src/components/Slider.tsx`` and ``common.tsx``) labels a
control with ``<label for=uuid>``, which names dropdowns, checkboxes and number inputs (their
``<input id=uuid>``) but not a slider: the ``id`` sits on Mantine's slider root (a ``<div>``,
not labelable), its thumb (``role="slider"``) gets ``aria-label=""`` and the number box beside
it no id at all, so a screen reader announces "slider" with no name. Its hints are Mantine
tooltips that open on hover and close only when the pointer leaves, so after a click on a
control the tooltip stays over it (and over the dropdown that the click opened). viser offers
no label or aria hook for either.

The least invasive fix is a small script the lab sends each page through viser's own
``RunJavascriptMessage`` (how viser itself installs plotly.js; same origin, so the page's
Content-Security-Policy, which confines connections, is untouched): it names every slider's
thumb and number box from the visible label, and hides tooltips from a press until the
pointer moves to another control; it also darkens the control labels (viser's "dimmed" grey is
below normal contrast guidelines). It depends on viser 1.1.1's DOM (label → slider root →
thumb and number box in one row): :func:`install_page_script` refuses a viser version other than
:data:`~fltve_lab.lab.security.TESTED_VISER` loudly, and ``tests/browser/test_lecturer_view.py`` reads the names through Playwright's
accessibility tree, so a client that changes its DOM fails that test.
"""

from __future__ import annotations

import dataclasses

import viser
from viser import _messages

from fltve_lab.lab.security import TESTED_VISER, HardeningError

__all__ = ["PAGE_SCRIPT", "install_page_script", "NUMBER_BOX_SUFFIX", "LABEL_COLOR"]

NUMBER_BOX_SUFFIX = ", value"
"""A slider's number box is named "<label>, value" (the thumb: "<label>")."""

LABEL_COLOR = "#3b4147"
"""Control labels' colour (10.4:1 on white; viser's "dimmed" grey is 3.3:1)."""

PAGE_SCRIPT = r"""
(() => {
  if (window.__fltveLabPage) return;
  window.__fltveLabPage = { named: 0, unnamed: [] };
  const state = window.__fltveLabPage;
  // Name each slider (its thumb) and the number box beside it after the visible label.
  const nameControls = () => {
    let named = 0;
    const unnamed = [];
    for (const label of document.querySelectorAll("label[for]")) {
      const root = document.getElementById(label.htmlFor);
      if (!root) continue;
      const text = label.textContent.trim();
      const thumb = root.querySelector('[role="slider"]');
      if (!thumb) continue;  // a dropdown, checkbox or number input: <label for> names it
      if (thumb.getAttribute("aria-label") !== text) thumb.setAttribute("aria-label", text);
      const box = root.parentElement && root.parentElement.querySelector("input:not([type=hidden])");
      if (box) {
        const boxName = text + "__SUFFIX__";
        if (box.getAttribute("aria-label") !== boxName) box.setAttribute("aria-label", boxName);
      } else {
        unnamed.push(text);
      }
      named += 1;
    }
    state.named = named;
    if (unnamed.length && String(unnamed) !== String(state.unnamed)) {
      console.error("fltve-lab: the viser client's slider layout changed; no number box beside", unnamed);
    }
    state.unnamed = unnamed;
  };
  let queued = false;
  new MutationObserver(() => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => { queued = false; nameControls(); });
  }).observe(document.body, { childList: true, subtree: true });
  nameControls();

  // Tooltips: hidden from a press until the pointer enters another control.
  const style = document.createElement("style");
  // Control labels: viser draws them in Mantine's "dimmed" grey (#868e96, 3.3:1 on white, below
  // the 4.5:1 of WCAG AA for text this size); LABEL_COLOR reads from the back of a room.
  style.textContent = "html.fltve-pressed .mantine-Tooltip-tooltip { display: none !important; }\n"
    + "label[for] { color: __LABEL_COLOR__; }";
  document.head.appendChild(style);
  let pressed = null;
  const controlOf = (element) => {
    let node = element;
    for (let i = 0; node && i < 8; i += 1, node = node.parentElement) {
      if (node.querySelector && node.querySelector("label")) return node;
    }
    return element && element.parentElement ? element.parentElement.parentElement || element : element;
  };
  document.addEventListener("pointerdown", (event) => {
    pressed = controlOf(event.target);
    document.documentElement.classList.add("fltve-pressed");
  }, true);
  document.addEventListener("pointerover", (event) => {
    if (pressed && !pressed.contains(event.target) && !event.target.closest(".mantine-Tooltip-tooltip")) {
      pressed = null;
      document.documentElement.classList.remove("fltve-pressed");
    }
  }, true);
})();
""".replace("__SUFFIX__", NUMBER_BOX_SUFFIX).replace("__LABEL_COLOR__", LABEL_COLOR)
"""Runs once per page (a second copy returns at once); ``window.__fltveLabPage.named`` counts
the sliders it named (read by the browser test)."""


def install_page_script(target) -> None:
    """Send :data:`PAGE_SCRIPT` to one tab (a :class:`viser.ClientHandle`) or every tab (the
    :class:`viser.ViserServer`, whose message buffer hands it to tabs that connect later).

    Raises:
        HardeningError: A viser version the script was not written against, or one without
            ``RunJavascriptMessage(source)``: the names would silently be missing.
    """
    message = getattr(_messages, "RunJavascriptMessage", None)
    fields = [field.name for field in dataclasses.fields(message)] if message is not None else []
    interface = getattr(target.gui, "_websock_interface", None)
    if viser.__version__ not in TESTED_VISER or fields != ["source"] or not hasattr(interface, "queue_message"):
        raise HardeningError.viser_changed(
            "has another client DOM, RunJavascriptMessage(source) or GUI _websock_interface than the page script "
            "was written for", "name sliders and close tooltips (check fltve_lab/lab/page_script.py)")
    interface.queue_message(message(source=PAGE_SCRIPT))
