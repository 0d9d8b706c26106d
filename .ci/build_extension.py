#!/usr/bin/env python3
"""Build the HOI Animator extension zip for linux-x64 (``make extension``).

Steps:

1. Check that the ``wheels`` list of ``blender_manifest.toml`` bundles exactly
   the packages of ``BUNDLED`` at the versions pinned in ``requirements.lock``,
   for CPython 3.11 on linux-x64, and never numpy (Blender ships numpy 1.26).
2. Download the listed wheel files into ``./wheels`` with pip (binary wheels
   only, no dependencies, for the target platform and Python). Files already
   there are kept, so the step is idempotent; ``wheels/`` is gitignored.
3. Build the zip with Blender's own extension builder, ``blender_ext.py build``
   from the ``bl_pkg`` add-on shipped inside the bpy module (a plain Python
   script: it needs no running Blender), then ``blender_ext.py validate`` the
   zip, and print the zip's path on the last line of stdout.

``--if-stale`` skips step 3 when the zip already exists, is newer than every
file it would contain and contains exactly those files (the installed-zip test
uses it). ``--check`` only runs step 1.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "blender_manifest.toml"
LOCK = ROOT / "requirements.lock"
WHEEL_DIR = ROOT / "wheels"

# Distributions bundled for Blender (normalised names). Their versions come
# from requirements.lock; their exact wheel files are listed in the manifest.
BUNDLED = (
    "scipy",
    "mcap",
    "mcap-protobuf-support",
    "foxglove-schemas-protobuf",
    "protobuf",
    "zstandard",
    "lz4",
)
# Never bundled: Blender ships its own numpy (1.26 in Blender 5.0) and a second
# copy would shadow it.
FORBIDDEN = ("numpy",)

PYTHON_VERSION = "3.11"
PYTHON_TAGS = {"cp311", "cp3", "py3", "py311", "cp310", "cp39", "cp38", "cp37"}
ABI_TAGS = {"cp311", "abi3", "none"}
# Blender 5.0 for Linux needs glibc 2.28, so wheels up to manylinux_2_28 work.
PIP_PLATFORMS = (
    "manylinux_2_28_x86_64",
    "manylinux_2_27_x86_64",
    "manylinux_2_17_x86_64",
    "manylinux2014_x86_64",
    "manylinux_2_5_x86_64",
    "manylinux1_x86_64",
    "linux_x86_64",
)
_MANYLINUX = re.compile(r"^(manylinux_(\d+)_(\d+)|manylinux(1|2010|2014)|linux)_x86_64$")
_MANYLINUX_LEGACY = {"1": (2, 5), "2010": (2, 12), "2014": (2, 17)}


class BuildError(Exception):
    """A problem with the manifest, the lock, the wheels or the build."""


def normalise(name: str) -> str:
    """PEP 503 normalised distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path = LOCK) -> dict[str, str]:
    """``{normalised name: version}`` of the ``name==version`` lines of the lock."""
    pins = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        if not sep:
            raise BuildError(f"{path.name}:{number}: expected 'name==version', got {line!r}")
        pins[normalise(name.strip())] = version.strip()
    return pins


def read_manifest(path: Path = MANIFEST) -> dict:
    with path.open("rb") as fh:
        return tomllib.load(fh)


def parse_wheel_filename(filename: str) -> dict:
    """Split ``name-version(-build)?-python-abi-platform.whl`` into its tags."""
    if not filename.endswith(".whl"):
        raise BuildError(f"{filename}: not a wheel file name")
    parts = filename[:-4].split("-")
    if len(parts) not in (5, 6):
        raise BuildError(f"{filename}: not a valid wheel file name")
    return {
        "name": normalise(parts[0]),
        "version": parts[1],
        "python": set(parts[-3].split(".")),
        "abi": set(parts[-2].split(".")),
        "platform": set(parts[-1].split(".")),
    }


def _platform_ok(tags: set[str]) -> bool:
    for tag in tags:
        if tag == "any":
            return True
        match = _MANYLINUX.match(tag)
        if not match:
            continue
        if match.group(2):
            glibc = (int(match.group(2)), int(match.group(3)))
        elif match.group(4):
            glibc = _MANYLINUX_LEGACY[match.group(4)]
        else:
            glibc = (0, 0)
        if glibc <= (2, 28):
            return True
    return False


def check_wheels(manifest: dict, pins: dict[str, str]) -> list[str]:
    """Check the manifest's ``wheels`` against the lock; return the file names.

    Raises BuildError listing every problem found.
    """
    entries = manifest.get("wheels")
    if not isinstance(entries, list):
        raise BuildError(f"{MANIFEST.name}: 'wheels' must be a list of ./wheels/<file>.whl paths")
    if manifest.get("platforms") != ["linux-x64"]:
        raise BuildError(f"{MANIFEST.name}: expected platforms = [\"linux-x64\"], "
                         f"got {manifest.get('platforms')!r}")
    problems = []
    seen: dict[str, str] = {}
    filenames = []
    for entry in entries:
        if not (isinstance(entry, str) and entry.startswith("./wheels/") and entry.count("/") == 2):
            problems.append(f"{entry!r}: must be a path ./wheels/<file>.whl")
            continue
        filename = entry.split("/")[-1]
        try:
            info = parse_wheel_filename(filename)
        except BuildError as exc:
            problems.append(str(exc))
            continue
        name = info["name"]
        if name in FORBIDDEN:
            problems.append(f"{filename}: {name} must never be bundled (Blender ships it)")
            continue
        if name not in BUNDLED:
            problems.append(f"{filename}: {name} is not one of the bundled packages {BUNDLED}")
        if name in seen:
            problems.append(f"{filename}: {name} is listed twice (also {seen[name]})")
        seen[name] = filename
        pinned = pins.get(name)
        if pinned is None:
            problems.append(f"{filename}: {name} is not pinned in {LOCK.name}")
        elif info["version"] != pinned:
            problems.append(f"{filename}: version {info['version']} but {LOCK.name} pins {name}=={pinned}")
        if not info["python"] & PYTHON_TAGS or not info["abi"] & ABI_TAGS:
            problems.append(f"{filename}: not a wheel for CPython {PYTHON_VERSION}")
        if not _platform_ok(info["platform"]):
            problems.append(f"{filename}: not a wheel for linux-x64 (glibc <= 2.28)")
        filenames.append(filename)
    for name in BUNDLED:
        if name not in seen:
            problems.append(f"{name}=={pins.get(name, '?')} is not listed in the manifest's wheels")
    if problems:
        raise BuildError("the manifest's wheels do not match the lock:\n  " + "\n  ".join(problems))
    return filenames


def pip_download(requirement: str, dest: Path) -> list[Path]:
    """Download one binary wheel for linux-x64 / CPython 3.11 into ``dest``."""
    command = [sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
               "--only-binary=:all:", "--no-deps", "--python-version", PYTHON_VERSION,
               "--implementation", "cp", "--abi", "cp311", "--abi", "abi3", "--abi", "none"]
    for platform in PIP_PLATFORMS:
        command += ["--platform", platform]
    command += ["--platform", "any", "--dest", str(dest), requirement]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"pip download {requirement} failed:\n{result.stderr.strip()}")
    return sorted(dest.glob("*.whl"))


def ensure_wheels(filenames: list[str], log=print) -> None:
    """Download every listed wheel missing from ./wheels (idempotent)."""
    WHEEL_DIR.mkdir(exist_ok=True)
    for filename in filenames:
        target = WHEEL_DIR / filename
        if target.is_file() and zipfile.is_zipfile(target):
            continue
        info = parse_wheel_filename(filename)
        requirement = f"{info['name']}=={info['version']}"
        log(f"downloading {requirement} -> wheels/{filename}")
        with tempfile.TemporaryDirectory(prefix="hoi-wheel-") as tmp:
            got = pip_download(requirement, Path(tmp))
            match = [p for p in got if p.name == filename]
            if not match:
                raise BuildError(
                    f"pip chose {[p.name for p in got]} for {requirement}, not {filename}: "
                    f"put the file pip chose into the manifest's wheels")
            partial = target.with_name(target.name + ".part")
            shutil.copyfile(match[0], partial)
            partial.replace(target)


def blender_ext_path() -> Path:
    """Blender's extension command line, as shipped inside the bpy module."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy module is not installed (run `make setup`)")
    for location in spec.submodule_search_locations:
        found = sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if found:
            return found[-1]
    raise BuildError("blender_ext.py not found inside the bpy module")


def _load_blender_ext():
    spec = importlib.util.spec_from_file_location("_hoi_blender_ext", blender_ext_path())
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def expected_contents(manifest: dict) -> set[str]:
    """The files Blender's builder puts into the zip, using its own path matcher."""
    ext = _load_blender_ext()
    patterns = manifest.get("build", {}).get("paths_exclude_pattern", [])
    matcher = ext.PathPatternMatch(patterns)
    extra = {"blender_manifest.toml"} | {w.removeprefix("./") for w in manifest.get("wheels", [])}

    def keep(relpath: str, is_dir: bool) -> bool:
        relpath = relpath.replace(os.sep, "/")
        return not matcher.test_path(relpath + "/" if is_dir else relpath)

    found = {rel.replace(os.sep, "/") for _, rel in ext.scandir_recursive(str(ROOT), filter_fn=keep)}
    return found | extra


def zip_path(manifest: dict, out: Path) -> Path:
    return out / f"{manifest['id']}-{manifest['version']}.zip"


def is_fresh(zip_file: Path, manifest: dict) -> bool:
    """True when ``zip_file`` holds exactly the current files and is newer than all."""
    if not zip_file.is_file():
        return False
    try:
        expected = expected_contents(manifest)
        with zipfile.ZipFile(zip_file) as zf:
            names = {n for n in zf.namelist() if not n.endswith("/")}
    except Exception:
        return False
    if names != expected:
        return False
    built = zip_file.stat().st_mtime
    return all((ROOT / name).stat().st_mtime <= built for name in expected)


def run_builder(out: Path, manifest: dict, log=print) -> Path:
    builder = blender_ext_path()
    out.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, str(builder), "build", "--source-dir", str(ROOT),
               "--output-dir", str(out)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"Blender's builder failed ({' '.join(command)}):\n"
                         f"{result.stdout}{result.stderr}")
    target = zip_path(manifest, out)
    if not target.is_file():
        raise BuildError(f"Blender's builder did not write {target}:\n{result.stdout}")
    result = subprocess.run([sys.executable, str(builder), "validate", str(target)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"Blender's validator rejected {target}:\n{result.stdout}{result.stderr}")
    log(f"built with {builder.relative_to(builder.parents[6])} build; validate: "
        f"{result.stdout.strip() or 'ok'}")
    return target


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="dist", help="output folder (default: dist)")
    parser.add_argument("--if-stale", action="store_true",
                        help="reuse the zip in --out when it is up to date")
    parser.add_argument("--check", action="store_true",
                        help="only check the manifest's wheels against the lock")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if not out.is_absolute():
        out = ROOT / out

    def log(message):
        print(message, file=sys.stderr)

    try:
        manifest = read_manifest()
        filenames = check_wheels(manifest, read_lock())
        log(f"manifest wheels match {LOCK.name}: {len(filenames)} wheels")
        if args.check:
            return 0
        ensure_wheels(filenames, log)
        target = zip_path(manifest, out)
        if args.if_stale and is_fresh(target, manifest):
            log(f"up to date: {target}")
        else:
            target = run_builder(out, manifest, log)
            with zipfile.ZipFile(target) as zf:
                count = len(zf.namelist())
            log(f"{target.name}: {count} files, {target.stat().st_size / 1e6:.1f} MB")
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    print(target)
    return 0


if __name__ == "__main__":
    sys.exit(main())
