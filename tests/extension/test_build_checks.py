"""The build script's check of the manifest's wheels against requirements.lock."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_build():
    spec = importlib.util.spec_from_file_location("hoi_build_extension",
                                                  ROOT / ".ci" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build = load_build()


def test_repository_manifest_matches_lock():
    names = build.check_wheels(build.read_manifest(), build.read_lock())
    assert {build.parse_wheel_filename(n)["name"] for n in names} == set(build.BUNDLED)


def edited(change):
    manifest = build.read_manifest()
    manifest["wheels"] = change(list(manifest["wheels"]))
    return manifest


@pytest.mark.parametrize("change, message", [
    (lambda w: w + ["./wheels/numpy-1.26.4-cp311-cp311-manylinux_2_17_x86_64.whl"],
     "never be bundled"),
    (lambda w: [x.replace("scipy-1.17.1", "scipy-1.16.0") for x in w], "pins scipy==1.17.1"),
    (lambda w: [x for x in w if "/lz4-" not in x], "lz4==4.4.5 is not listed"),
    (lambda w: [x.replace("manylinux_2_27_x86_64.manylinux_2_28_x86_64", "win_amd64")
                for x in w], "not a wheel for linux-x64"),
    (lambda w: [x.replace("-cp311-cp311-", "-cp312-cp312-") if "zstandard" in x else x
                for x in w], "not a wheel for CPython 3.11"),
    (lambda w: [x.replace("./wheels/", "./") for x in w], "must be a path ./wheels/"),
    (lambda w: w + [w[1]], "listed twice"),
])
def test_mismatches_are_refused(change, message):
    with pytest.raises(build.BuildError, match=message):
        build.check_wheels(edited(change), build.read_lock())
