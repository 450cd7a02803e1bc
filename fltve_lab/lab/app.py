"""`fltve-lab serve`: the viser page that shows FLTVE (18) and the conventional (19) live.

Cold start: with ``background=True`` (what ``fltve-lab serve`` uses) the page is served at once
and says "preparing the controllers …" while a preparing thread builds the engine, whose first
build compiles the numba kernels (~9 s with an empty cache); the controls, Play included, appear
when it is done (``LabServer.ready``).

Threads: the engine thread steps the controllers (:mod:`fltve_lab.lab.engine`); one display
thread pushes scene, charts and readouts at :data:`DISPLAY_HZ` inside ``server.atomic()``,
whatever ι is; viser's own threads run the web server and the GUI callbacks, which only
submit settings. Every tab sees the same lab (all elements are server-wide); a tab closing
changes nothing.
"""

from __future__ import annotations

import errno
import socket
import sys
import threading
import time as _time
from collections import deque
from collections.abc import Callable

import viser

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import LabGui
from fltve_lab.lab.inputs import ClientInputs
from fltve_lab.lab.plots import LabPlots
from fltve_lab.lab.scene import LabScene, is_planar
from fltve_lab.lab.security import Guard, ServePolicy, harden, page_url, serve_policy
from fltve_lab.lab.settings import LabSettings, default_width_deg
from fltve_lab.robots import Robot, load_robot

__all__ = ["serve", "LabServer", "PortInUseError", "DISPLAY_HZ", "PREPARING_NOTICE"]

DISPLAY_HZ = 25.0
"""Scene, chart and readout refresh rate (Hz), independent of the control rate 1/ι."""

PREPARING_NOTICE = (
    "**Preparing the controllers …**\n\n"
    "The first start after installing compiles them (about 10 s); later starts load them from the "
    "cache. The controls and Play appear here when they are ready."
)
"""What the page shows while the engine is being built in the background."""

_IDLE_WAIT_S = 0.2  # when nothing changes the display thread wakes this often, no more


class PortInUseError(ConfigurationError):
    """The requested port is taken (viser would silently pick the next one; we refuse).

    Attributes:
        host: The interface asked for.
        port: The port asked for.
    """

    def __init__(self, host: str, port: int):
        self.host = host
        self.port = port
        super().__init__(
            f"port {port} on {host} is already in use; stop the other server or choose another port "
            f"(e.g. fltve-lab serve --port {port + 1})"
        )


def _check_port_free(host: str, port: int) -> None:
    """Raise :class:`PortInUseError` if nothing could listen on (host, port) now."""
    if port == 0:
        return  # the OS picks a free port
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        # Same option asyncio's server sets: a port in TIME_WAIT is free, a listener is not.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            if error.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUseError(host, port) from None
            raise ConfigurationError(f"cannot listen on {host}:{port}: {error.strerror}") from None


def _url(host: str, port: int, token: str | None) -> str:
    shown = "localhost" if host in ("0.0.0.0", "::", "") else host
    return page_url(shown, port, token)


class LabServer:
    """A running lab: the viser server, the engine and the display thread.

    Build it with :func:`serve`. Attributes are for tests and embedding; ``stop`` ends all.

    Attributes:
        server: The viser server.
        engine: The lab engine.
        scene: The 3-D scene.
        gui: The control panel.
        plots: The charts.
        guard: The request policy of :func:`fltve_lab.lab.security.harden` (foreign Origin,
            rebinding Host and a missing token get 403; viser's share tunnel is off).
        inputs: The checks every client GUI value passes before viser applies it
            (:class:`fltve_lab.lab.inputs.ClientInputs`).
        policy: The validated host, port, token and origins (:func:`~fltve_lab.lab.security.serve_policy`;
            a bind beyond loopback always has a token, generated if none was given).
        url: Where the page is served (with ``?token=`` when a token is required).
        display_errors: Frames the display thread skipped after an exception (it carries on).
        last_display_error: The last such exception, or None.
        ready: Set once the engine and the controls exist (or preparing failed).
        startup_error: Why preparing failed (shown in the page), or None.
        prepare_s: Seconds the engine and controls took to build (the kernels' compilation).

    ``engine``, ``scene``, ``gui`` and ``plots`` exist once ``ready`` is set: at once without
    ``background``, after the compilation with it.
    """

    def __init__(
        self,
        robot: Robot,
        host: str,
        port: int,
        settings: LabSettings,
        path_scale: float,
        token: str | None = None,
        allowed_origins: tuple[str, ...] = (),
        allow_share: bool = False,
        *,
        background: bool = False,
        engine_factory: Callable[..., LabEngine] = LabEngine,
        policy: ServePolicy | None = None,
    ):
        # The same policy wherever the lab is started from (CLI, serve(), this class).
        self.policy = policy or serve_policy(host, port, token, allowed_origins)
        host, port, token = self.policy.host, self.policy.port, self.policy.token
        _check_port_free(host, port)
        self._allow_share = allow_share
        self.robot = robot
        self.server = viser.ViserServer(host=host, port=port, label="fltve-lab", verbose=False)
        if port != 0 and self.server.get_port() != port:  # lost a race for the port: refuse
            self.server.stop()
            raise PortInUseError(host, port)
        try:
            self.guard: Guard = harden(
                self.server, token=token, allowed_origins=self.policy.allowed_origins, allow_share=allow_share
            )
            self.inputs = ClientInputs(self.server).install()
        except Exception:
            self.server.stop()
            raise
        self.port = self.server.get_port()
        self.url = _url(host, self.port, token)
        self._frames: deque[float] = deque(maxlen=int(2 * DISPLAY_HZ))
        self.display_errors = 0
        self.last_display_error: str | None = None
        self._stop = threading.Event()
        self._display: threading.Thread | None = None
        self._prepared = threading.Lock()  # stop() and the end of _prepare never interleave
        self.ready = threading.Event()
        self.startup_error: str | None = None
        self.prepare_s: float | None = None
        self._engine_factory = engine_factory
        self.server.gui.configure_theme(show_share_button=allow_share, control_width="medium", brand_color=(31, 119, 180))
        if not background:
            try:
                self._prepare(settings, path_scale)
            except Exception:
                self.server.stop()
                raise
            return
        self._notice = self.server.gui.add_markdown(PREPARING_NOTICE)
        self._preparer = threading.Thread(
            target=self._prepare_in_background, args=(settings, path_scale), name="fltve-lab-prepare", daemon=True
        )
        self._preparer.start()

    def _prepare(self, settings: LabSettings, path_scale: float) -> None:
        """Build the engine (the first build compiles the kernels), the page's controls, and start."""
        started = _time.monotonic()
        engine = self._engine_factory(self.robot, settings, path_scale=path_scale)
        with self._prepared:
            if self._stop.is_set():
                return  # stopped while compiling: build nothing
            self.engine = engine
            notice = getattr(self, "_notice", None)
            if notice is not None:
                notice.remove()
            self._build()
            self.engine.start()
            self._display = threading.Thread(target=self._display_loop, name="fltve-lab-display", daemon=True)
            self._display.start()
            self.prepare_s = _time.monotonic() - started
            self.ready.set()

    def _prepare_in_background(self, settings: LabSettings, path_scale: float) -> None:
        try:
            self._prepare(settings, path_scale)
        except Exception as error:  # the page says why; the server keeps serving
            self.startup_error = f"{type(error).__name__}: {error}"
            if not self._stop.is_set():
                self._notice.content = f"**The lab could not start:** {self.startup_error}"
            self.ready.set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Block until the controllers are ready (or failed: see ``startup_error``); False on timeout."""
        return self.ready.wait(timeout)

    def _build(self) -> None:
        server = self.server
        server.scene.set_up_direction("+z")
        snapshot = self.engine.latest
        self.scene = LabScene(server, self.robot, snapshot, on_target=self.engine.set_target)
        server.gui.main_panel.dock_left()
        server.gui.main_panel.set_width(340)
        self.gui = LabGui(server, self.engine, f"{self.robot.name}: {self.robot.description}",
                          on_baseline=self._set_baseline, display_rate=self.display_rate, inputs=self.inputs)
        self._plot_panel = server.gui.add_panel()
        with self._plot_panel.add_tab("Live plots", viser.Icon.CHART_LINE):
            self.plots = LabPlots(server, tuple(self.robot.kinematics.joint_names), snapshot,
                                  planar=is_planar(self.robot), panel=self._plot_panel)
        self._plot_panel.dock_right()
        self._plot_panel.set_width(420)

    def _set_baseline(self, visible: bool) -> None:
        self.scene.set_baseline_visible(visible)
        self.plots.set_baseline_visible(visible)

    def display_rate(self) -> float:
        """Measured refresh rate of the page (Hz) over the last ~2 s; 0 when idle."""
        frames = list(self._frames)
        if len(frames) < 2 or _time.monotonic() - frames[-1] > 1.0:
            return 0.0
        return (len(frames) - 1) / (frames[-1] - frames[0])

    def _display_loop(self) -> None:
        period = 1.0 / DISPLAY_HZ
        version = -1
        pushed_wishes = None
        while not self._stop.is_set():
            started = _time.monotonic()
            snapshot = self.engine.wait_newer(version, _IDLE_WAIT_S)
            # A refused input (gui._error) changes no snapshot: redraw for it too, or a paused
            # lab would never show why the change did not apply.
            wishes = (self.scene._wanted_baseline, self.plots._wanted, self.gui._error)
            if snapshot.version != version or wishes != pushed_wishes:
                try:
                    with self.server.atomic():
                        self.scene.update(snapshot)
                        self.plots.update(snapshot)
                        self.gui.update(snapshot)
                except Exception as error:
                    if self._stop.is_set():
                        return  # handles removed while stopping
                    # The page must not freeze for good: viser's message buffer sets an asyncio
                    # Event from this thread, which now and then races its event loop
                    # ("RuntimeError: deque mutated during iteration"; the soak met it after 380 s).
                    # The message is already buffered: skip the frame and redo it next period.
                    self.display_errors += 1
                    self.last_display_error = f"{type(error).__name__}: {error}"
                else:
                    version, pushed_wishes = snapshot.version, wishes
                    self._frames.append(_time.monotonic())
            # A fixed display rate: never faster than DISPLAY_HZ, however fast the engine.
            self._stop.wait(max(0.0, period - (_time.monotonic() - started)))

    def stop(self) -> None:
        """Stop the display thread, the engine and the web server (frees the port)."""
        with self._prepared:
            self._stop.set()
        if self.ready.is_set() and self.startup_error is None:
            self.engine.stop()
            self._display.join(timeout=5.0)
        self.server.stop()

    def __enter__(self) -> "LabServer":
        return self

    def __exit__(self, *args) -> None:
        self.stop()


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
) -> LabServer:
    """Serve the lab and print its URL.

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
            cookie), or None; see :func:`fltve_lab.lab.security.make_token`.
        allowed_origins: Extra origins allowed to open the websocket (a reverse proxy's).
        allow_share: Let clients ask viser for a public share tunnel (off: refused server-side).
        block: Serve until Ctrl+C, then stop and return; False returns at once (tests).
        background: Serve the page at once and build the controllers behind it (the page says
            "preparing the controllers …" until Play is available); default: ``block``. False
            returns only once the lab is complete.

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
    # Port first: a busy port is refused before the (possibly slow) controller compilation.
    _check_port_free(host, port)
    # A spatial arm starts with a band wide enough for the paper's path (30°, planar 15°).
    settings = settings or LabSettings(width_deg=default_width_deg(is_planar(loaded)))
    background = block if background is None else background
    lab = LabServer(loaded, host, port, settings, path_scale, allow_share=allow_share, background=background,
                    policy=policy)
    print(f"fltve-lab: the lab is at {lab.url}  (robot {loaded.name}; Ctrl+C stops)", flush=True)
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
