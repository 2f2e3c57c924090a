"""Shared pytest options: hardware tests run only when a device is named."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--dxl-port", default=None, help="serial port of a real Dynamixel bus")
    parser.addoption("--dxl-id", default=1, type=int, help="ID of the servo on --dxl-port")
    parser.addoption("--dxl-baud", default=57600, type=int, help="baud rate of --dxl-port")
    parser.addoption("--camera", default=None, help="camera device index or path for rig tests")
    parser.addoption(
        "--camera-calib",
        default=None,
        help="camera.yaml of --camera (mpcmech calibrate camera), for rig tests",
    )
    parser.addoption(
        "--rig-mechanism",
        default=None,
        help="OUT folder of the printed mechanism on the real rig (mechanism.json "
        "with tags); the rig tests work on copies of it",
    )
    parser.addoption(
        "--rig-rpm", default=20.0, type=float, help="driver speed of the real-rig tests (rpm)"
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    port = config.getoption("--dxl-port")
    camera = config.getoption("--camera")
    for item in items:
        if "hardware" not in item.keywords:
            continue
        needs_camera = "camera" in item.keywords
        if port is None:
            item.add_marker(pytest.mark.skip(reason="hardware test: no --dxl-port given"))
        elif needs_camera and camera is None:
            item.add_marker(pytest.mark.skip(reason="hardware test: no --camera given"))


# One real synthesis of the 1R1T example at a reduced budget, shared by every test
# module that needs a synthesized mechanism (synthesis takes most of a CI run). Each
# consumer copies the folder so the stages it runs do not see each other's outputs.
CI_SYNTH_BUDGET = {"pool_size": 8, "max_attempts": 16, "dx_values": (5.0,), "workers": 2, "seed": 0}


def synthesize_example(example: str, settings, out):
    """A real synthesis of examples/EXAMPLE.yaml written to OUT; returns the search result."""
    from synth.motion import load_motion
    from synth.output import mechanism_dict, write_mechanism
    from synth.search import synthesize

    root = Path(__file__).resolve().parents[1]
    motion = load_motion(root / "examples" / f"{example}.yaml")
    result = synthesize(motion, settings)
    write_mechanism(out, mechanism_dict(motion, result, settings))
    return result


def built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build) -> Path:
    """A folder `build(out)` makes once per test run, shared by every pytest-xdist worker
    (a session fixture is otherwise made once per worker: with `--dist loadfile` both
    workers synthesized the 1R1T and built its parts, each with both cores' pools). The
    first worker to ask builds it under an exclusive lock; the others wait for it and read
    it. Consumers must not write into it (copy it first). Without xdist, or where
    `fcntl` is missing, every session builds its own."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        fcntl = None
    if fcntl is None or os.environ.get("PYTEST_XDIST_WORKER") is None:
        out = tmp_path_factory.mktemp(name) / "out"
        build(out)
        return out
    root = tmp_path_factory.getbasetemp().parent / "shared"  # this run's, every worker's
    root.mkdir(exist_ok=True)
    out, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.exists():
                if out.exists():  # a worker that failed to build it
                    shutil.rmtree(out)
                build(out)
                done.touch()
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return out


@pytest.fixture(scope="session")
def synth_1r1t_dir(tmp_path_factory: pytest.TempPathFactory):
    from synth.search import SearchSettings

    def build(out: Path) -> None:
        synthesize_example("rocker_slide_1r1t", SearchSettings(**CI_SYNTH_BUDGET), out)

    return built_once(tmp_path_factory, "synth_1r1t", build)


@pytest.fixture()
def copy_of_synth_1r1t(synth_1r1t_dir, tmp_path):
    dst = tmp_path / "1r1t"
    shutil.copytree(synth_1r1t_dir, dst)
    return dst


# The geometry stage on that mechanism, once per session (test_geometry, test_sim). Coarse
# sampling keeps it short; the full 360-pose runs are in benchmarks/geometry.py. The same
# angles are used to carve and to check, and the check looks half a step off them (the
# worst case between carve poses).
GEOMETRY_CARVE_POSES = 90
GEOMETRY_CHECK_ANGLES = 90


def build_and_check(out, **geometry_options) -> tuple[dict, bool]:
    """`build_geometry` then `check_parts` on OUT at the tests' coarse sampling; returns
    the check report (OUT/check.json) and whether the check passed."""
    import json

    from mpcmech.errors import CheckFailed
    from synth.geometry_cli import build_geometry, check_parts

    def strict(path):
        """The file as RFC 8259 JSON: no Infinity or NaN (jq and JSON.parse reject them)."""

        def refuse(token):
            raise AssertionError(f"{path}: {token} is not JSON")

        return json.loads(path.read_text(), parse_constant=refuse)

    build_geometry(out, carve_poses=GEOMETRY_CARVE_POSES, **geometry_options)
    strict(out / "mechanism.json")
    try:
        check_parts(out, angles=GEOMETRY_CHECK_ANGLES)
        return strict(out / "check.json"), True
    except CheckFailed:
        return strict(out / "check.json"), False


@pytest.fixture(scope="session")
def geometry_1r1t(synth_1r1t_dir, tmp_path_factory):
    """The parts of `synth_1r1t_dir` (OUT, shared: copy before writing) and check.json."""
    import json

    def build(out: Path) -> None:
        shutil.copytree(synth_1r1t_dir, out)
        build_and_check(out, preview=True)

    out = built_once(tmp_path_factory, "geometry_1r1t", build)
    return out, json.loads((out / "check.json").read_text())


def follower_plan(out):
    """The mechanism in OUT, the tests' coarse parameters, its pair samples and its
    follower's plan (the pieces the carve and the swept tests use)."""
    from synth.geometry.parts import GeometryParams, choose_ribs, plan_follower
    from synth.mechanism_io import load_mechanism, pair_samples

    mech = load_mechanism(out)
    prm = GeometryParams(samples=120)
    pairs = pair_samples(mech, prm.samples)
    tr = mech["motion"]["translation_mm"]
    ribs, _ = choose_ribs(mech, pairs, prm)
    plan = plan_follower(pairs, mech["class"], prm, (min(tr), max(tr)), ribs)
    return mech, prm, pairs, plan
