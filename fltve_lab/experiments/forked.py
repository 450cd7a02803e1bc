"""One call run in a forked child process while the caller goes on (reproduce's figures, QP runs).

matplotlib and pink hold the GIL, so a thread would not overlap with the compiled simulations;
a forked child shares everything already built without copying or pickling it and sends back
only its (picklable) result. Where fork is not wanted or the child fails, :meth:`ForkedCall.result`
runs the call in the caller, so a failure raises there, never silently in a child.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Callable
from typing import Generic, TypeVar

__all__ = ["ForkedCall"]

T = TypeVar("T")


def _child(call: Callable[[], object], send) -> None:
    """Body of the child: send ("ok", value) or ("error", text)."""
    try:
        send.send(("ok", call()))
    except BaseException as error:  # noqa: BLE001 - reported to the parent, which runs the call again
        send.send(("error", f"{type(error).__name__}: {error}"))
    finally:
        send.close()


class ForkedCall(Generic[T]):
    """``call()`` in a forked child, started at once.

    Args:
        call: What to run; its result must be picklable.
        parallel: Fork a child (the caller decides: Linux, fork available, 2+ CPUs) or run
            ``call`` in :meth:`result`.

    Attributes:
        process: The child, or None when not forked (or once joined).
    """

    def __init__(self, call: Callable[[], T], *, parallel: bool):
        self.call = call
        self.process = None
        if parallel:
            context = multiprocessing.get_context("fork")
            self.receive, send = context.Pipe(duplex=False)
            for stream in (sys.stdout, sys.stderr):  # nothing buffered may be written twice
                stream.flush()
            self.process = context.Process(target=_child, args=(call, send), daemon=True)
            self.process.start()
            send.close()

    def forked_result(self) -> tuple[bool, T | None]:
        """(True, the child's value), or (False, None) if there was no child or it failed."""
        if self.process is None:
            return False, None
        try:
            status, payload = self.receive.recv()
        except EOFError:
            status, payload = "crashed", None
        finally:
            self.close()
        return (True, payload) if status == "ok" else (False, None)

    def result(self, here: Callable[[], T] | None = None) -> T:
        """The child's value; else (no child, or it failed) ``here()`` or ``call()`` run here."""
        ok, value = self.forked_result()
        if ok:
            return value  # type: ignore[return-value]
        return (here or self.call)()

    def close(self) -> None:
        """Join the child (terminating it if the caller is leaving early)."""
        if self.process is None:
            return
        process, self.process = self.process, None
        if process.is_alive() and not self.receive.poll():
            process.terminate()
        process.join()
        self.receive.close()
