"""The running lab (:class:`LabServer`): the viser server, the sessions (or the lecture lab), their
engines, the display."""

from __future__ import annotations

import errno
import functools
import socket
import threading
import time as _time
from collections.abc import Callable

import viser

from fltve_lab.errors import ConfigurationError, FltveError
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.inputs import ClientInputs
from fltve_lab.lab.lecture import Lecture, ReadOnlyEngine, disable_inputs
from fltve_lab.lab.pacing import tick_period
from fltve_lab.lab.policy import ServePolicy, page_url, serve_policy
from fltve_lab.lab.security import Guard, harden, live_connections, request_path
from fltve_lab.lab.sessions import (
    GRACE_S, IDLE_S, LabFull, LabSession, SessionManager, default_max_sessions, release_memory, route,
)
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.views import LabView
from fltve_lab.model.robots import Robot

__all__ = ["LabServer", "PortInUseError", "check_port_free", "DISPLAY_HZ", "PREPARING_NOTICE"]

DISPLAY_HZ = 25.0
"""Scene, chart and readout refresh rate (Hz), independent of the control rate 1/ι."""

PREPARING_NOTICE = (
    "**Preparing the controllers …**\n\n"
    "The first start after installing compiles them (about 10 s); later starts load them from the "
    "cache. The controls and Play appear here when they are ready."
)


class PortInUseError(ConfigurationError):
    """The requested ``port`` on ``host`` is taken (viser would silently pick the next one; we refuse)."""

    def __init__(self, host: str, port: int):
        self.host = host
        self.port = port
        super().__init__(
            f"port {port} on {host} is already in use; stop the other server or choose another port "
            f"(e.g. fltve-lab serve --port {port + 1})"
        )


def check_port_free(host: str, port: int) -> None:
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


class LabServer:
    """A running lab; build it with :func:`fltve_lab.lab.app.serve`. Attributes are for tests and
    embedding; ``stop`` ends all.

    By default every tab has a session of its own (:mod:`fltve_lab.lab.sessions`): its own
    engine, scene, panel and charts, drawn with viser's per-client APIs. With ``shared`` the
    lab is today's one lab for all tabs, drawn server-wide: a presenter drives it and every
    other tab follows read-only (:mod:`fltve_lab.lab.lecture`); a viewer can take a copy of the
    lecturer's settings into a session of its own.

    Threads: each engine runs its own thread (one thread ticking every engine was measured
    and lost, README "How sessions run"); one display thread pushes every page's frames
    (scene, charts, readouts, each inside ``atomic()``) round-robin, at most :data:`DISPLAY_HZ`
    each whatever ι is, and gives way when an engine falls behind (the simulation has priority
    over the page); viser's own threads run the web server and the GUI callbacks, which only
    submit settings.

    Cold start: with ``background=True`` (what ``fltve-lab serve`` uses) the page is served at once
    and says "preparing the controllers …" while a preparing thread builds the engine, whose first
    build compiles the numba kernels (5–30 s with an empty cache, a warm start under a second); the
    controls, Play included, appear when it is done (:attr:`ready`).

    Attributes:
        engine, scene, gui, plots: The lecture lab's (``shared`` only, once ``ready``).
        lecture: The presenter/viewer rules (``shared`` only).
        guard, inputs: The request policy (:func:`fltve_lab.lab.security.harden`) and the checks
            of every client GUI value, for the server-wide page and each tab's own.
        policy: The validated host, port, token and origins (:func:`~fltve_lab.lab.policy.serve_policy`).
        url: Where the page is served (with ``?token=`` when a token is required).
        display_errors, last_display_error: Frames the display thread skipped after an
            exception (it carries on), and the last such exception.
        ready: Set once the controllers are compiled and the lab can open sessions (or
            preparing failed).
        startup_error: Why preparing failed (shown in the page), or None.
        prepare_s: Seconds the first engine took to build (the kernels' compilation).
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
        shared: bool = False,
        presenter_token: str | None = None,
        local_presenter: bool = True,
        max_sessions: int | None = None,
        grace_s: float = GRACE_S,
        idle_s: float = IDLE_S,
        clock: Callable[[], float] = _time.monotonic,
        draw: str = "tab",
    ):
        # The same policy wherever the lab is started from (CLI, serve(), this class).
        self.policy = policy or serve_policy(host, port, token, allowed_origins)
        host, port, token = self.policy.host, self.policy.port, self.policy.token
        if draw not in ("tab", "server"):
            raise ConfigurationError(f"draw must be 'tab' or 'server', got {draw!r}")
        self.draw = draw
        check_port_free(host, port)  # before the (possibly slow) first build compiles the controllers
        self.robot = robot
        self.shared = bool(shared)
        self._settings = settings
        self._path_scale = path_scale
        self._engine_factory = engine_factory
        self.sessions = SessionManager(
            self._new_engine, max_sessions=max_sessions or default_max_sessions(), grace_s=grace_s, idle_s=idle_s,
            clock=clock, on_open=self._session_opened, on_close=self._session_closed,
        )
        self.server = viser.ViserServer(host=host, port=port, label="fltve-lab", verbose=False)
        if port != 0 and self.server.get_port() != port:  # lost a race for the port: refuse
            self.server.stop()
            raise PortInUseError(host, port)
        try:
            self.guard: Guard = harden(
                self.server, token=token, allowed_origins=self.policy.allowed_origins, allow_share=allow_share
            )
            self.inputs = ClientInputs(self.server).install()
            self._connections = live_connections(self.server)
            self.lecture = (Lecture(self.server, self.sessions, presenter_token, self._connections, local_presenter,
                                    gate=draw == "server")
                            if self.shared else None)
        except Exception:
            self.server.stop()
            raise
        # Per-tab sessions in the URL path: "/" -> a new "/s/<id>/" (sessions.route).
        self.guard.router = functools.partial(route, sessions=self.sessions, shared=self.shared, lecture=self.lecture)
        self.port = self.server.get_port()
        self.url = page_url("localhost" if host in ("0.0.0.0", "::", "") else host, self.port, token)
        self.presenter_url = (None if self.lecture is None or presenter_token is None
                              else f"{self.url}{'&' if '?' in self.url else '?'}presenter={presenter_token}")
        self.display_errors = 0
        self.last_display_error: str | None = None
        self._stop = threading.Event()
        self._display: threading.Thread | None = None
        self._prepared = threading.Lock()  # stop() and the end of _prepare never interleave
        self._build_lock = threading.Lock()  # one page is built at a time (viser's thread pool)
        self._client_session: dict[int, LabSession] = {}
        self._camera_framed = False
        self._waiting: dict[int, viser.ClientHandle] = {}
        self._notices: dict[int, object] = {}
        self.ready = threading.Event()
        self.startup_error: str | None = None
        self.prepare_s: float | None = None
        self.server.gui.configure_theme(show_share_button=allow_share, control_width="medium", brand_color=(31, 119, 180))
        self.server.scene.set_up_direction("+z")
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(self._client_disconnected)
        if not background:
            try:
                self._prepare()
            except Exception:
                self.stop()
                raise
            return
        if self.shared:
            self._notice = self.server.gui.add_markdown(PREPARING_NOTICE)
        self._preparer = threading.Thread(target=self._prepare_in_background, name="fltve-lab-prepare", daemon=True)
        self._preparer.start()

    # ------------------------------------------------------------------ engines

    def _new_engine(self, settings: LabSettings | None = None) -> LabEngine:
        return self._engine_factory(self.robot, settings or self._settings, path_scale=self._path_scale)

    def _session_opened(self, session: LabSession) -> None:
        engine = session.engine
        engine.on_request = lambda: self.sessions.touch(session)
        engine.start()
        self._pace_engines(opening=engine)

    def _pace_engines(self, opening: LabEngine | None = None) -> None:
        """Give every session's engine (and ``opening``'s, not listed yet) the tick period for
        this many sessions: 40 ms from :data:`~fltve_lab.lab.pacing.MANY` on."""
        engines = [session.engine for session in self.sessions.sessions()]
        if opening is not None and opening not in engines:
            engines.append(opening)
        period = tick_period(len(engines))
        for engine in engines:
            engine.tick_s = period

    def _behind(self) -> bool:
        """Whether any engine owes more than a tick of steps (the display then gives way)."""
        engines = [session.engine for session in self.sessions.sessions()]
        if self.shared and hasattr(self, "engine"):
            engines.append(self.engine)
        return any(engine.behind for engine in engines)

    def _session_closed(self, session: LabSession) -> None:
        """Tell the session's tabs why, take its page down, stop and drop its engine."""
        with session.lock:
            views = list(session.views.items())
        for client_id, view in views:
            self._client_session.pop(client_id, None)
            try:
                client = view.target
                client.gui.reset()
                client.scene.reset()
                client.gui.add_markdown(f"**This lab session is closed.** {session.closed or ''}")
            except Exception:  # the tab may be gone already
                pass
        session.engine.stop()
        self._pace_engines()

    # ------------------------------------------------------------------ start-up

    def _prepare(self) -> None:
        """Build the first engine (its first build compiles the kernels), then open the lab."""
        started = _time.monotonic()
        engine = self._new_engine()
        with self._prepared:
            if self._stop.is_set():
                return  # stopped while compiling: build nothing
            if self.shared:
                self.engine = engine
                notice = getattr(self, "_notice", None)
                if notice is not None:
                    notice.remove()
                self.lecture.bind(engine, self._copy_session)
                self.lecture_session = LabSession(None, engine, _time.monotonic())
                if self.draw == "server":  # one page for every tab: the cheapest for a big audience
                    view = LabView(self.server, engine, DISPLAY_HZ, inputs=self.inputs)
                    self.lecture_session.views[-1] = view
                    self.scene, self.gui, self.plots = view.scene, view.gui, view.plots
                engine.start()
            else:
                engine.stop()  # only compiled the kernels: each session builds its own
            self._display = threading.Thread(target=self._display_loop, name="fltve-lab-display", daemon=True)
            self._display.start()
            self.prepare_s = _time.monotonic() - started
            self.ready.set()
        for client in list(self._waiting.values()):  # tabs that arrived while compiling
            self._open_page(client)

    def _prepare_in_background(self) -> None:
        try:
            self._prepare()
        except Exception as error:  # the page says why; the server keeps serving
            self.startup_error = f"{type(error).__name__}: {error}"
            if not self._stop.is_set():
                text = f"**The lab could not start:** {self.startup_error}"
                if self.shared:
                    self._notice.content = text
                for notice in list(self._notices.values()):
                    try:
                        notice.content = text
                    except Exception:
                        pass
            self.ready.set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Block until the controllers are ready (or failed: see ``startup_error``); False on timeout."""
        return self.ready.wait(timeout)

    # ------------------------------------------------------------------ requests and tabs

    def _client_connected(self, client: viser.ClientHandle) -> None:
        if not self.ready.is_set():
            self._waiting[client.client_id] = client
            self._notices[client.client_id] = client.gui.add_markdown(PREPARING_NOTICE)
            if not self.ready.is_set():
                return
        self._open_page(client)  # it takes the tab off the waiting list

    def _open_page(self, client: viser.ClientHandle) -> None:
        """Give a tab its page: its session's (a reload resumes it), or the lecture lab's."""
        self._waiting.pop(client.client_id, None)
        notice = self._notices.pop(client.client_id, None)
        if self.startup_error is not None or self._stop.is_set():
            return
        if notice is not None:
            notice.remove()
        path = request_path(self._connections, client.client_id)
        session_id = self.sessions.ids.from_path(path)
        if self.shared and session_id is None:
            if self.draw == "server":
                self.lecture.joined(client)
                return
            presenter = self.lecture.is_presenter(client.client_id)
            engine = self.engine if presenter else ReadOnlyEngine(self.engine, self.lecture.refused)
            with self._build_lock:
                self.inputs.install_client(client)
                view = LabView(client, engine, DISPLAY_HZ, extra=self.lecture.panel_lines(client),
                               inputs=self.inputs)
                if not presenter:
                    disable_inputs(client.gui)
                self._client_session[client.client_id] = self.lecture_session
                with self.lecture_session.lock:
                    self.lecture_session.views[client.client_id] = view
            return
        try:
            session = self.sessions.claim(session_id)
        except (LabFull, FltveError) as error:
            client.gui.add_markdown(f"**{error}**")
            with client.gui.add_modal("fltve-lab"):
                client.gui.add_markdown(str(error))
            return
        with self._build_lock, session.lock:
            if session.closed is not None:
                client.gui.add_markdown(f"**This lab session is closed.** {session.closed}")
                return
            self.inputs.install_client(client)  # the hostile-trial checks, for this tab's own page
            view = LabView(client, session.engine, DISPLAY_HZ, inputs=self.inputs)
            if not self._camera_framed:  # every new tab starts framed on the default robot
                self._camera_framed = True
                view.scene.frame_initial_camera()
            self._client_session[client.client_id] = session
            self.sessions.attached(session, client.client_id, view)

    def _client_disconnected(self, client: viser.ClientHandle) -> None:
        self._waiting.pop(client.client_id, None)
        self._notices.pop(client.client_id, None)
        session = self._client_session.pop(client.client_id, None)
        if session is not None and session.session_id is None:  # the lecture lab stays
            with session.lock:
                session.views.pop(client.client_id, None)
        elif session is not None:
            self.sessions.detached(session, client.client_id)
        if self.lecture is not None:
            self.lecture.left(client)

    def _copy_session(self, settings: LabSettings) -> LabSession:
        """A new session that starts with ``settings`` (a viewer's "take a copy")."""
        session = self.sessions.claim(None)
        session.engine.update(**{name: getattr(settings, name) for name in settings.__dataclass_fields__
                                 if name != "playing"})
        return session

    # ------------------------------------------------------------------ display

    def _display_loop(self) -> None:
        """Push every page's frames, round-robin, each at most DISPLAY_HZ; close idle sessions.

        A pass draws every page that has something new once. When a pass takes longer than the
        period every page's rate drops alike (degrades evenly); when an engine is behind real
        time the loop rests as long again as it worked, so the simulation gets the GIL first.
        """
        period = 1.0 / DISPLAY_HZ
        next_reap = 0.0
        while not self._stop.is_set():
            started = _time.monotonic()
            drew = False
            try:
                lecture = [self.lecture_session] if self.shared else []
                for session in lecture + self.sessions.sessions():
                    snapshot = session.engine.take()
                    with session.lock:
                        views = list(session.views.values())
                    for view in views:
                        if view.due(snapshot):
                            drew = self._push(view, snapshot) or drew
                if started >= next_reap:
                    next_reap = started + 1.0
                    if self.sessions.reap():
                        release_memory()
            except Exception as error:  # never let the display thread die
                self.display_errors += 1
                self.last_display_error = f"{type(error).__name__}: {error}"
            session = view = views = snapshot = None  # hold no closed session while resting
            work = _time.monotonic() - started
            rest = max(0.0, period - work)
            if self._behind():
                rest = max(rest, work)
            if not drew:
                rest = max(rest, period)
            self._stop.wait(rest)

    def _push(self, view: LabView, snapshot) -> bool:
        if view.push(snapshot):
            return True
        if self._stop.is_set():
            return False
        self.display_errors += 1
        self.last_display_error = view.last_error
        return False

    @property
    def display_running(self) -> bool:
        """Whether the display thread is alive (it never dies of a frame's error)."""
        return self._display is not None and self._display.is_alive()

    @property
    def preparing(self) -> bool:
        """Whether the background thread that builds the first engine is still at work."""
        preparer = getattr(self, "_preparer", None)
        return preparer is not None and preparer.is_alive()

    def display_rate(self) -> float:
        """The lecture lab's refresh rate (Hz) over the last ~2 s (``shared`` only; 0 else)."""
        session = getattr(self, "lecture_session", None)
        view = session.views.get(-1) if session is not None else None
        return view.display_rate() if view is not None else 0.0

    def stop(self) -> None:
        """Stop the display thread, every engine and the web server (frees the port)."""
        with self._prepared:
            self._stop.set()
        if self._display is not None:
            self._display.join(timeout=5.0)
        self.sessions.close_all()
        if self.shared and hasattr(self, "engine"):
            self.engine.stop()
        self.server.stop()
