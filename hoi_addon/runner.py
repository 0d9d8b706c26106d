"""Run a core job with progress: console lines in the background, a modal operator in the UI.

A core job is a generator that yields ``(step, total, label)`` while it works
and returns its result (``return result`` inside the generator; the value of
its StopIteration). ``step`` counts from 0 or 1 up to ``total``; ``total``
may be 0 or None when unknown; ``label`` says what is being done
("tracking frame 12"). Cancelling a job closes the generator, so its
``finally`` blocks run.

* :func:`run_job` steps a job to the end synchronously (``blender
  --background``, scripts, the ``execute`` of an operator) and prints progress
  lines.
* :class:`ModalJobMixin` turns a job into a modal operator: the job is
  stepped on a window-manager timer for a short time budget per tick, the
  progress bar (``window_manager.progress_begin/update/end``) and the status
  bar text follow it, Esc cancels, and ``cleanup`` runs however it ends. An
  operator whose job keeps what it has done (e.g. frames tracked so far) can
  apply that after Esc in ``finish_cancelled``.
* :class:`DialogJobMixin` (a ModalJobMixin) asks for the operator's settings in
  a dialog first and runs modally after it; :class:`FileJobMixin` does the same
  after ImportHelper's file browser. Both run synchronously in the background.
"""

from __future__ import annotations

import sys
import time

import bpy
from bpy_extras.io_utils import ImportHelper

from ..core.errors import HoiError

_SENTINEL = object()


def _fraction(step, total) -> float | None:
    try:
        if total and total > 0:
            return min(max(float(step) / float(total), 0.0), 1.0)
    except (TypeError, ValueError):
        pass
    return None


def format_progress(name: str, step, total, label) -> str:
    """One progress line: ``"<name>: [ 3/10]  30% <label>"`` (no fraction when total is unknown)."""
    fraction = _fraction(step, total)
    text = f" {label}" if label else ""
    if fraction is None:
        return f"{name}: [{step}]{text}"
    width = len(str(total))
    return f"{name}: [{step:>{width}}/{total}] {fraction * 100:3.0f}%{text}"


def _unpack(item):
    """A job's yielded item -> (step, total, label); tolerates shorter tuples and bare labels."""
    if isinstance(item, tuple):
        step = item[0] if len(item) > 0 else 0
        total = item[1] if len(item) > 1 else None
        label = item[2] if len(item) > 2 else ""
        return step, total, label
    return 0, None, "" if item is None else str(item)


def run_job(job, name: str = "HOI", out=None, min_interval: float = 0.5):
    """Step ``job`` to its end and return its result, printing progress lines.

    job : a generator yielding ``(step, total, label)`` and returning the result
    name : prefix of every line
    out : a callable taking one line (default: print to stdout, flushed)
    min_interval : seconds between printed lines (the first and the last
        progress item are always printed; 0 prints every item)

    Exceptions of the job propagate; on KeyboardInterrupt the job is closed
    (its ``finally`` blocks run) and the interrupt re-raised.
    """
    if out is None:
        def out(line):
            print(line, flush=True)
            sys.stdout.flush()
    last_time = None
    pending = None
    start = time.monotonic()
    try:
        while True:
            try:
                item = next(job)
            except StopIteration as stop:
                if pending is not None:
                    out(format_progress(name, *pending))
                out(f"{name}: done in {time.monotonic() - start:.1f} s")
                return stop.value
            pending = _unpack(item)
            now = time.monotonic()
            if last_time is None or now - last_time >= min_interval:
                out(format_progress(name, *pending))
                last_time, pending = now, None
    except KeyboardInterrupt:
        job.close()
        out(f"{name}: interrupted")
        raise


class ModalJobMixin:
    """Base for operators that run a core job modally with progress and Esc to cancel.

    Use as ``class HOI_OT_x(ModalJobMixin, bpy.types.Operator)`` and define:

    * ``make_job(self, context)`` -> the job generator (read settings here;
      raise HoiError for bad input, which is reported and cancels);
    * ``finish(self, context, result)`` -> ``{'FINISHED'}`` or
      ``{'CANCELLED'}``: apply the job's result to the scene;
    * optionally ``finish_cancelled(self, context)`` -> ``{'FINISHED'}`` or
      ``{'CANCELLED'}``: called after Esc, once the job is closed, to apply
      what it did before it was stopped (the operator keeps that itself, e.g.
      a result object the job fills as it goes). Return ``{'FINISHED'}`` when
      the scene was changed, so that Blender records an undo step. The
      default applies nothing and returns ``{'CANCELLED'}``;
    * optionally ``cleanup(self, context)``: runs once however the job ends
      (finished, cancelled, failed).

    ``invoke`` runs modally when there is a window and falls back to
    ``execute`` (synchronous, console progress) in the background.
    ``job_name`` names the job in the status bar and the console.
    """

    job_name = "HOI"
    #: seconds between timer ticks, and seconds of work per tick
    timer_interval = 0.05
    step_budget = 0.04

    _job = None
    _timer = None
    _progress_started = False
    _last_label = ""

    # -- to override --------------------------------------------------------------------
    def make_job(self, context):
        """The job generator to run; every operator using this mixin defines it."""
        raise TypeError(f"{type(self).__name__} uses ModalJobMixin but defines no make_job(context)")

    def finish(self, context, result):
        return {'FINISHED'}

    def finish_cancelled(self, context):
        """Apply the partial result of a job cancelled with Esc; by default nothing ({'CANCELLED'})."""
        return {'CANCELLED'}

    def cleanup(self, context):
        pass

    # -- synchronous --------------------------------------------------------------------
    def execute(self, context):
        try:
            job = self.make_job(context)
            try:
                result = run_job(job, self.job_name)
            finally:
                job.close()
            return self.finish(context, result)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        finally:
            self.cleanup(context)

    # -- modal --------------------------------------------------------------------------
    def invoke(self, context, event):
        if context.window is None or getattr(context.window_manager, "windows", None) is None \
                or len(context.window_manager.windows) == 0:
            return self.execute(context)
        return self.start_modal(context)

    def start_modal(self, context):
        """Start the job and step it on a timer in this window; {'RUNNING_MODAL'} or {'CANCELLED'}."""
        state = self.start_job(context)
        if state != {'RUNNING_MODAL'}:
            return state
        wm = context.window_manager
        self._timer = wm.event_timer_add(self.timer_interval, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def start_job(self, context):
        """Make the job and start the progress display; {'RUNNING_MODAL'} or {'CANCELLED'}."""
        try:
            self._job = self.make_job(context)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            self.cleanup(context)
            return {'CANCELLED'}
        context.window_manager.progress_begin(0.0, 1.0)
        self._progress_started = True
        self._last_label = ""
        self._status(context, "starting (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC':
            return self.cancel_job(context)
        if event.type == 'TIMER':
            return self.step(context)
        return {'PASS_THROUGH'}

    def step(self, context, budget: float | None = None):
        """Advance the job for up to ``budget`` seconds (at least one item).

        Returns {'RUNNING_MODAL'} while it runs, then what ``finish`` returns,
        or {'CANCELLED'} after a HoiError (reported).
        """
        budget = self.step_budget if budget is None else budget
        deadline = time.monotonic() + budget
        item = _SENTINEL
        try:
            while True:
                try:
                    item = next(self._job)
                except StopIteration as stop:
                    self._end(context)
                    try:
                        return self.finish(context, stop.value)
                    except HoiError as exc:
                        self.report({'ERROR'}, str(exc))
                        return {'CANCELLED'}
                    finally:
                        self.cleanup(context)
                if time.monotonic() >= deadline:
                    break
        except HoiError as exc:
            self._end(context)
            self.report({'ERROR'}, str(exc))
            self.cleanup(context)
            return {'CANCELLED'}
        except BaseException:
            self._end(context)
            self.cleanup(context)
            raise
        step, total, label = _unpack(item)
        fraction = _fraction(step, total)
        if fraction is not None:
            context.window_manager.progress_update(fraction)
        self._last_label = format_progress(self.job_name, step, total, label)
        self._status(context, self._last_label.partition(": ")[2] + "  (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def cancel_job(self, context):
        """Stop the job (Esc): close the generator, report, apply the partial result, clean up.

        Returns what ``finish_cancelled`` returns ({'CANCELLED'} by default, and
        after a HoiError of ``finish_cancelled``, which is reported).
        """
        if self._job is not None:
            self._job.close()
        self._end(context)
        self.report({'WARNING'}, f"{self.job_name}: cancelled")
        try:
            return self.finish_cancelled(context)
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        finally:
            self.cleanup(context)

    def cancel(self, context):
        """Blender calls this when it ends the modal operator itself (e.g. closing the file)."""
        if self._job is not None:
            self._job.close()
            self._end(context)
            self.cleanup(context)

    # -- helpers ------------------------------------------------------------------------
    def _status(self, context, text):
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            workspace.status_text_set(f"{self.job_name}: {text}" if text else None)

    def _end(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        if self._progress_started:
            wm.progress_end()
            self._progress_started = False
        self._status(context, None)
        self._job = None


def _no_window(context) -> bool:
    """True in ``--background`` or without a window: a job then runs synchronously."""
    return bpy.app.background or context.window is None


class DialogJobMixin(ModalJobMixin):
    """A ModalJobMixin whose button first asks for the operator's settings in a dialog.

    ``invoke`` opens ``invoke_props_dialog`` (titled ``bl_label``, its button ``dialog_confirm``;
    ``prepare_dialog`` fills the properties it shows first); the ``execute`` right after the dialog
    runs the job modally (progress bar, Esc). Scripts (``bpy.ops.hoi.x(...)``), ``--background``
    and a redo from Adjust Last Operation run it synchronously with console progress, as does
    ``invoke`` without a window.
    """

    dialog_confirm = "OK"
    _modal_next = False  # set by invoke: the execute after its dialog runs modally

    def prepare_dialog(self, context):
        """Set what the dialog shows before it opens; by default nothing."""

    def invoke(self, context, event):
        if _no_window(context):
            return ModalJobMixin.execute(self, context)
        self.prepare_dialog(context)
        self._modal_next = True
        return context.window_manager.invoke_props_dialog(self, title=self.bl_label,
                                                          confirm_text=self.dialog_confirm)

    def execute(self, context):
        modal, self._modal_next = self._modal_next, False
        if not modal or _no_window(context):
            # scripts, --background, and a redo from Adjust Last Operation: synchronous
            return ModalJobMixin.execute(self, context)
        # right after the dialog: run modally with a progress bar (Esc cancels)
        return self.start_modal(context)


class FileJobMixin(ModalJobMixin):
    """A ModalJobMixin for an ImportHelper operator: the file browser first, then the job modally.

    Use as ``class HOI_OT_x(FileJobMixin, bpy.types.Operator, ImportHelper)``. In ``--background``
    or without a window ``execute`` runs the job synchronously with console progress.
    """

    def invoke(self, context, event):
        return ImportHelper.invoke(self, context, event)

    def execute(self, context):
        if _no_window(context):
            return ModalJobMixin.execute(self, context)
        # after the file browser: run modally with a progress bar (Esc cancels)
        return self.start_modal(context)


__all__ = ["run_job", "format_progress", "ModalJobMixin", "DialogJobMixin", "FileJobMixin"]
