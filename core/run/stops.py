"""Stop requests: Ctrl-C (SIGINT) and SIGTERM (`kill`, `timeout`, a batch scheduler's stop) end a
command alike, as a KeyboardInterrupt, so a training run saves its last checkpoint and says how to
resume instead of dying mid-epoch without a word."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator, Optional

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """The stop signal that arrived while a command ran, if one did."""

    def __init__(self) -> None:
        self.signal: Optional[signal.Signals] = None
        self.waiting = False  # it came inside a ``stops_deferred`` block and is raised at its end

    @property
    def terminated(self) -> bool:
        return self.signal == signal.SIGTERM


_running: Optional[StopRequest] = None  # the request of the command that runs now
_deferring = 0  # how deep in ``stops_deferred`` blocks the main thread is


@contextmanager
def stops_as_interrupts() -> Iterator[StopRequest]:
    """While the block runs, either signal raises KeyboardInterrupt and is remembered. A signal the
    process was started with ignored (a job started in the background) stays ignored."""
    global _running
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield request
        return

    def interrupt(signum, frame):
        request.signal = signal.Signals(signum)
        if _deferring:
            request.waiting = True
            return
        raise KeyboardInterrupt

    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s, handler in previous.items():
        if handler is not signal.SIG_IGN:
            signal.signal(s, interrupt)
    outer, _running = _running, request
    try:
        yield request
    finally:
        _running = outer
        for s, handler in previous.items():
            signal.signal(s, handler)


def raise_if_stopped() -> None:
    """Raise the KeyboardInterrupt of a stop whose own was lost: Python drops an exception that a
    signal handler raises inside a finaliser or a fork hook ("Exception ignored in ..."), which a
    data loader's workers run at every epoch's start and end. Long loops call this at their steps."""
    if _running is not None and _running.signal is not None:
        raise KeyboardInterrupt


@contextmanager
def stops_deferred(raise_after: bool = True) -> Iterator[None]:
    """A stop that comes while the block runs is raised when it ends: a checkpoint's write is not cut
    in half (torch's writer turns the interrupt into its own error), and a process the block forks
    starts with the signals blocked, so a data loader's worker, which must ignore them, cannot die
    of one that came before it could. Inside a finaliser, which would drop it, ``raise_after=False``
    leaves it to the next :func:`raise_if_stopped`."""
    global _deferring
    main = threading.current_thread() is threading.main_thread()  # where the handler runs
    held = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    _deferring += main
    try:
        yield
    finally:
        # Python runs the handler of a signal the kernel held inside this call: still deferred.
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
        _deferring -= main
        came = main and not _deferring and _running is not None and _running.waiting
        if came:  # reset even when the block failed: the stop is remembered for raise_if_stopped
            _running.waiting = False
    if came and raise_after:
        raise KeyboardInterrupt


def ignore_stops(worker: int = 0) -> None:
    """A data loader's ``worker_init_fn`` (hence ``worker``, unused): Ctrl-C and a scheduler's SIGTERM
    reach every process of the group, and a worker killed by them would make the main process fail
    with torch's "worker is killed" while it saves its interrupted run. The main process ends them."""
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)  # which also drops one that waits
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
