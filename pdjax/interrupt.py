"""Ctrl-C during a run: it reaches Python within a moment, wherever the run is, and never splits a frame.

Python handles a signal only between bytecodes, so a press during a compiled chunk or an XLA
compilation would wait until that call returns (seconds to minutes).  `wait_ready` waits for a
chunk's result in short sleeps instead of blocking in XLA, and `call` runs a compilation in a helper
thread while the main thread waits in short joins.  `deferred` holds a press back while a frame is
being written, so that every series of the output ends at the same frame.  `once` makes the first
press the only one: Ctrl-C in a terminal signals the whole process group, and a wrapper such as
``timeout`` passes on a second SIGINT at the same moment, which would otherwise cut the first one's
handling short.

Only the main thread receives signals; elsewhere these are plain calls.
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import jax

POLL_S = 0.002


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C: ``step`` reached, ``frames`` written to ``path`` (None: no file); ``dump``:
    the text dump a resume must be told of (one outside the output's folder)."""

    def __init__(self, step: int, frames: int, path: str | None, dump: str | None = None):
        super().__init__(step, frames, path)
        self.step, self.frames, self.path, self.dump = step, frames, path, dump

    def __str__(self) -> str:
        if self.path is None:
            return f"interrupted at step {self.step}"
        command = f"pdjax run --resume {self.path}" + (f" --dump {self.dump}" if self.dump else "")
        if self.frames == 0:
            return f"interrupted before the first frame; {self.path} holds the scene and no frame; run it with: {command}"
        return (f"interrupted at step {self.step}; {self.frames} frames in {self.path}, which is complete up to "
                f"its last frame; continue with: {command}")


def _main() -> bool:
    return threading.current_thread() is threading.main_thread()


def wait_ready(tree: Any) -> Any:
    """``tree`` (the outputs of one dispatched computation) once computed."""
    leaves = [x for x in jax.tree.leaves(tree) if hasattr(x, "is_ready")]
    if leaves and _main():
        while not leaves[0].is_ready():  # one computation: its outputs are ready together
            time.sleep(POLL_S)
    return jax.block_until_ready(tree)


def call(fn: Callable[[], Any]) -> Any:
    """``fn()``, run in a helper thread while the main thread waits where Ctrl-C can reach it.  An
    interrupted call goes on in its (daemon) thread until it ends; its result is dropped."""
    if not _main():
        return fn()
    box: dict[str, Any] = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as e:  # handed to the caller's thread
            box["error"] = e

    t = threading.Thread(target=target, name="pdjax-compile", daemon=True)
    t.start()
    while t.is_alive():
        t.join(0.05)
    if "error" in box:
        raise box["error"]
    return box["value"]


@contextmanager
def deferred() -> Iterator[None]:
    """Ctrl-C held back until the block ends, then delivered."""
    if not _main():
        yield
        return
    got: list[int] = []
    old = signal.signal(signal.SIGINT, lambda sig, frame: got.append(sig))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if got:
            if callable(old):
                old(signal.SIGINT, None)
            else:
                raise KeyboardInterrupt


@contextmanager
def absorbed() -> Iterator[None]:
    """Ctrl-C ignored until the block ends: a second press while a stopped run closes its file."""
    if not _main():
        yield
        return
    old = signal.signal(signal.SIGINT, lambda sig, frame: None)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def once() -> Iterator[None]:
    """Within the block, the first Ctrl-C raises KeyboardInterrupt and every later one is ignored."""
    if not _main():
        yield
        return

    def press(sig, frame):
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # before raising: a second signal finds it already set
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, press)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
