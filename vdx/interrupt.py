"""Ctrl-C (SIGINT) and SIGTERM of a run: one line and exit status 130, also while XLA compiles.

Python raises a KeyboardInterrupt only between bytecodes of the main thread. During a compile
that is when XLA's native code returns into JAX's compiler, and unwinding from there printed the
compiler's traceback and could crash the interpreter at shutdown (Segmentation fault, status
139). So a run's setup phases (env, learner and its state normalisation, program compiles, the
first evaluation) are `Guard.native(phase)` blocks: there a watcher thread, woken by the signal
itself (`signal.set_wakeup_fd`), runs the `on_exit` callbacks (the workdir lock, a save in
flight), prints `message(phase)` and ends the process with `os._exit(130)` at once. Outside
those blocks the signal is a KeyboardInterrupt as usual, which the loop turns into its
interrupted-at-step line. A train chunk with its evaluation and checkpoint is a
`Guard.deferred(notice, phase)` block: the main thread waits in native code until the chunk ends
(minutes on a CPU), so the first signal prints `notice()` at once and sets `stop_requested`, which
the loop reads when the block's work is done (it saves a checkpoint of that step and stops, so the
chunk waited for is kept); a second one ends the process at once, like a signal in a native
phase. Signals within `SAME_SIGNAL_S` of the first count as that one: GNU `timeout` sends its
signal twice, to the process and to its process group, and a multi-threaded process (XLA's)
takes both (benchmarks/RESULTS.md, GPU ledger 2026-12-24 10:15-11:31: the chunk in progress was
lost)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

EXIT_INTERRUPTED = 130
SIGNALS = tuple(s for s in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None))
                if s is not None)
SAME_SIGNAL_S = 0.25  # a second signal sooner than this after the first is the first one again


class Guard:
    """`with Guard(message) as guard:` around a run; `with guard.native(phase):` around each
    phase that runs native code. Where signals cannot be handled (not the main thread), a guard
    does nothing and the signals keep their handlers."""

    def __init__(self, message):
        self.message = message  # phase -> the line printed on stderr
        self.on_exit: list = []  # callables run (in order, errors ignored) before exiting
        self.phase: str | None = None
        self._deferred = None  # (notice callable, phase) of a deferred block
        self._first_signal_at = None  # time.monotonic() of the deferred block's first signal
        self.stop_requested = False  # a signal came during a deferred block
        self._lock = threading.Lock()
        self._saved = None

    def __enter__(self) -> "Guard":
        if threading.current_thread() is not threading.main_thread():
            return self
        read, write = os.pipe()
        os.set_blocking(write, False)
        handlers = {s: signal.signal(s, self._handler) for s in SIGNALS}
        self._saved = (handlers, signal.set_wakeup_fd(write), read, write)
        threading.Thread(target=self._watch, args=(read,), daemon=True,
                         name="vdx-interrupt").start()
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is None:
            return
        handlers, wakeup, read, write = self._saved
        self._saved = None
        signal.set_wakeup_fd(wakeup)
        for s, handler in handlers.items():
            signal.signal(s, handler)
        os.close(write)  # ends the watcher (its read returns b"")

    @contextlib.contextmanager
    def native(self, phase: str):
        """Inside: a signal ends the process at once with `message(phase)` and status 130."""
        before, self.phase = self.phase, phase
        try:
            yield
        finally:
            self.phase = before

    @contextlib.contextmanager
    def deferred(self, notice, phase: str):
        """Inside: the first signal prints `notice(again)` on stderr at once (made then: a save
        that ended meanwhile counts; "" prints nothing; `again` is how to send the second one:
        "Ctrl-C" after a SIGINT, "SIGTERM" after a SIGTERM) and sets `stop_requested`, for the
        caller to read after the block (no KeyboardInterrupt: the block's work is kept); a second
        one (`SAME_SIGNAL_S` or more later) ends the process at once with `message(phase)` and
        status 130."""
        before = self._deferred
        self._deferred, self._first_signal_at = (notice, phase), None
        try:
            yield
        finally:
            self._deferred = before

    def _handler(self, signum, frame):
        if self.phase is not None:
            self._exit(self.phase)  # the watcher may not have run yet
        if self._deferred is not None or self.stop_requested:
            self.stop_requested = True  # the watcher prints the notice (or ends the process)
            return
        raise KeyboardInterrupt

    def _watch(self, read: int) -> None:
        try:
            while True:
                data = os.read(read, 64)
                if not data:
                    return
                signalled = any(b in SIGNALS for b in data)  # one read is one signal
                phase, deferred = self.phase, self._deferred
                if signalled and phase is not None:
                    self._exit(phase)
                elif signalled and deferred is not None:
                    notice, deferred_phase = deferred
                    now = time.monotonic()
                    if self._first_signal_at is None:
                        self._first_signal_at = now
                        self.stop_requested = True
                        first = next(b for b in data if b in SIGNALS)
                        again = "Ctrl-C" if first == getattr(signal, "SIGINT", None) else "SIGTERM"
                        line = notice(again)
                        if line:
                            os.write(2, (line + "\n").encode())
                    elif now - self._first_signal_at >= SAME_SIGNAL_S:  # sooner: the first again
                        self._exit(deferred_phase)  # (GNU timeout: the process, then its group)
        finally:
            os.close(read)

    def _exit(self, phase: str) -> None:
        with self._lock:  # one line, even when the handler and the watcher both get here
            for callback in self.on_exit:
                try:
                    callback()
                except Exception:  # noqa: BLE001 - exiting anyway
                    pass
            try:
                sys.stdout.flush()
            except Exception:  # noqa: BLE001
                pass
            line = self.message(phase)
            if line:
                os.write(2, (line + "\n").encode())
            os._exit(EXIT_INTERRUPTED)
