"""Core jobs: generators that yield ``(step, total, label)`` and return a result.

Long work in ``core`` is written as such a generator (design.md), so that the
same job shows progress in the ``hoi`` command line (:class:`Progress`), in
Blender's modal operators and in ``blender --background`` (``hoi_addon.runner``).
"""

from __future__ import annotations

import sys
import time


def run(job):
    """Step a job generator to its end and return its result (no progress shown)."""
    while True:
        try:
            next(job)
        except StopIteration as stop:
            return stop.value


class Progress:
    """Terminal progress of a job: one rewritten line on a terminal, a line every few seconds otherwise."""

    def __init__(self, name: str, stream=None, interval: float = 2.0, unit: str | None = "frames"):
        """unit : what the job's steps are, for the rate ("frames" -> "12.3 frames/s"); None: no rate"""
        self.name, self.stream, self.unit = name, stream or sys.stderr, unit
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = 0.1 if self.tty else interval
        self.start = time.monotonic()
        self.last = None
        self.width = 0

    def update(self, step, total, label) -> None:
        now = time.monotonic()
        final = bool(total) and step == total
        if self.last is not None and now - self.last < self.interval and not final:
            return
        self.last = now
        if total:
            elapsed = now - self.start
            rate = step / elapsed if elapsed > 0 and step else 0.0
            text = f"{self.name}: [{step:>{len(str(total))}}/{total}] {100 * step / total:3.0f}% {label}"
            if rate and self.unit:
                text += f", {rate:.1f} {self.unit}/s"
        else:
            text = f"{self.name}: {label}"
        if self.tty:
            self.stream.write("\r" + text.ljust(self.width))
            self.width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()


def run_with(job, callback=None):
    """Step a job generator to its end, calling ``callback(step, total, label)`` (if given)
    after every step; return its result."""
    while True:
        try:
            step = next(job)
        except StopIteration as stop:
            return stop.value
        if callback is not None:
            callback(*step)


def nested(job, offset: int, total: int):
    """Run ``job`` as part of another job: yield its items as ``(offset + step, total, label)``, the step
    at most ``total - 1`` (the outer job's last step is its own), and return its result (use as
    ``result = yield from nested(job, offset, total)``). ``job`` is closed however it ends."""
    try:
        while True:
            try:
                step, _, label = next(job)
            except StopIteration as stop:
                return stop.value
            yield min(offset + step, total - 1), total, label
    finally:
        job.close()


def drive(job, progress: Progress | None):
    """Step a job generator to its end, reporting progress; return its result."""
    try:
        while True:
            try:
                step, total, label = next(job)
            except StopIteration as stop:
                return stop.value
            if progress is not None:
                progress.update(step, total, label)
    finally:
        job.close()
        if progress is not None:
            progress.done()
