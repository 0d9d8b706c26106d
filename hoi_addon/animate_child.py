"""The child process of ``hoi animate`` (core/cli_animate.py): one shot in a fresh Blender (the bpy module).

Run as a script, not imported: ``python hoi_addon/animate_child.py JOB_JSON``, where JOB_JSON is
one JSON object of keyword arguments for ``hoi_addon.shots.animate_shot`` (``blend_path``,
``export``, ``render_dir``, ``save``, ``frames``, ``engine``, ``tile``, ``columns``, ``preset``).
The Python running it must have the bpy module (``make setup`` installs bpy 5.0.1 in .venv).

The start-up, the answer and the stopping are ``hoi_addon/child_process.py``'s: it loads the
repository as the package ``hoi_animator``, registers the add-on and answers on stdout with JSON
lines (``{"progress": LINE}`` per step, then ``{"result": DICT}``, ``{"error": MESSAGE}`` or
``{"crash": TRACEBACK}``), Blender's own output going to stderr.

``hoi batch`` (core/cli_batch.py) runs this script too, one child per shot; it stops children
with SIGTERM, which the child turns into KeyboardInterrupt (exit status 130, outputs removed).
"""

import importlib

import child_process  # this script's folder is the first entry of sys.path


def animate(job, progress) -> dict:
    shots = importlib.import_module(f"{child_process.PACKAGE}.hoi_addon.shots")
    return shots.animate_shot(**job, progress=progress)


if __name__ == "__main__":
    child_process.run(__file__, animate, register=True)
