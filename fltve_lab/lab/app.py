"""`fltve-lab serve` (:func:`serve`): the viser page that shows FLTVE (18) and its baselines live,
a :class:`~fltve_lab.lab.server.LabServer` (its docstring explains the cold start)."""

from __future__ import annotations

import sys
import threading
import time as _time

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.policy import serve_policy
from fltve_lab.lab.server import LabServer
from fltve_lab.lab.sessions import GRACE_S, IDLE_S
from fltve_lab.lab.settings import LabSettings, default_width_deg
from fltve_lab.lab.snapshot import robot_view
from fltve_lab.model.robots import Robot, load_robot

__all__ = ["serve"]


def _announce_ready(lab: LabServer) -> None:
    lab.wait_ready()
    if lab.startup_error is not None:
        print(f"fltve-lab: the lab could not start: {lab.startup_error}", file=sys.stderr, flush=True)
    elif lab.prepare_s is not None:
        print(f"fltve-lab: controllers ready in {lab.prepare_s:.1f} s", flush=True)


def serve(
    robot: str | Robot = "planar6",
    host: str = "127.0.0.1",
    port: int = 8080,
    *,
    ee_frame: str | None = None,
    path_scale: float = 1.0,
    settings: LabSettings | None = None,
    token: str | None = None,
    allowed_origins: tuple[str, ...] = (),
    allow_share: bool = False,
    block: bool = True,
    background: bool | None = None,
    shared: bool = False,
    presenter_token: str | None = None,
    max_sessions: int | None = None,
    grace_s: float = GRACE_S,
    idle_s: float = IDLE_S,
    draw: str = "tab",
) -> LabServer:
    """Check the network settings, load the robot, serve the lab and print its URL.

    Args:
        robot: Robot name or URDF path (as ``fltve-lab run --robot``), or a loaded robot.
        host: Interface to bind; 127.0.0.1 by default (use 0.0.0.0 to serve the network; the
            lab then requires a token, generated and printed in the URL if none is given).
        port: TCP port, 0–65535; 0 lets the OS choose. A port in use is refused, never
            silently moved.
        ee_frame: End-effector frame for a URDF robot.
        path_scale: Size of the paths relative to the paper's.
        settings: Initial lab settings (default: the paper's h = 0.1 at ι = 0.01 s, paused).
        token: Access token every request must carry (``?token=`` in the printed URL, then a
            cookie), or None; see :func:`fltve_lab.lab.policy.make_token`.
        allowed_origins: Extra origins allowed to open the websocket (a reverse proxy's).
        allow_share: Let clients ask viser for a public share tunnel (off: refused server-side).
        block: Serve until Ctrl+C, then stop and return; False returns at once (tests).
        background: Serve the page at once and build the controllers behind it (the page says
            "preparing the controllers …" until Play is available); default: ``block``. False
            returns only once the lab is complete.
        shared: Lecture mode: one lab for every tab; the presenter (a tab of this machine, on
            loopback, or a holder of ``presenter_token``) drives, every other tab follows
            read-only. False (the default): every tab has a session of its own.
        presenter_token: The token in the presenter URL (``?presenter=``), lecture mode only;
            None: only tabs of this machine present.
        max_sessions: At most this many sessions at once (default
            :func:`~fltve_lab.lab.sessions.default_max_sessions`); the next tab is told the lab
            is full.
        grace_s: A session without tabs is kept this long (s) for a reload to resume it.
        idle_s: A session without input for this long (s) is closed and freed.
        draw: Lecture mode's page: "tab" (each tab its own view of the lecture lab; viewers
            can take a copy) or "server" (one page drawn for every tab, the cheapest for a
            large audience; no copies).

    Returns:
        The running (``block=False``) or stopped (``block=True``) :class:`LabServer`.

    Raises:
        PortInUseError: The port is taken.
        RobotError: The robot cannot be loaded.
        ConfigurationError: Invalid settings, address, token or origin.
        HardeningError: viser's internals moved (a viser upgrade); the lab refuses to run open.
    """
    # Host, port, token and origins first: refused before a robot loads or viser prints anything.
    policy = serve_policy(host, port, token, allowed_origins)
    if policy.token_generated:
        print("fltve-lab: the lab is exposed beyond this machine; an access token was generated", flush=True)
    loaded = load_robot(robot, ee_frame) if isinstance(robot, str) else robot
    # A spatial arm starts with a band wide enough for the paper's path (30°, planar 15°).
    settings = settings or LabSettings(width_deg=default_width_deg(robot_view(loaded).planar))
    background = block if background is None else background
    if presenter_token is not None and not shared:
        raise ConfigurationError("--presenter-token needs --shared (lecture mode)")
    lab = LabServer(loaded, host, port, settings, path_scale, allow_share=allow_share, background=background,
                    policy=policy, shared=shared, presenter_token=presenter_token,
                    max_sessions=max_sessions, grace_s=grace_s, idle_s=idle_s, draw=draw)
    print(f"fltve-lab: the lab is at {lab.url}  (robot {loaded.name}; Ctrl+C stops)", flush=True)
    if shared:
        print("fltve-lab: lecture mode: every tab shows one lab; tabs of this machine present"
              + (f", and so does whoever opens {lab.presenter_url}" if lab.presenter_url else "")
              + "; the others follow read-only", flush=True)
    else:
        print(f"fltve-lab: every tab gets a lab session of its own (at most {lab.sessions.max_sessions})", flush=True)
    if background:
        print("fltve-lab: preparing the controllers (the first start compiles them); the page shows Play when ready",
              flush=True)
        threading.Thread(target=_announce_ready, args=(lab,), name="fltve-lab-announce", daemon=True).start()
    if not block:
        return lab
    try:
        while True:
            _time.sleep(3600)
    except KeyboardInterrupt:
        print("fltve-lab: stopping", flush=True)
    finally:
        lab.stop()
    return lab
