"""`mpcmech demo`: the whole pipeline on the bundled 1R1T example, on simulated hardware.

synth → geometry → check → sim → simulated rig run → report. Each stage is the real
command, run in this process through the CLI (`mpcmech.cli.cli`, `standalone_mode=False`),
so what the demo shows is exactly what a user gets from the commands one by one. A stage
whose module is not in this installation yet is skipped with a printed note; nothing is
faked. The one stand-in: without the geometry stage there is no tag layout, so the demo
adds the vision module's example layout to the demo's own mechanism.json, says so there
(`tags_source`) and on the terminal.

Re-running the demo on the same folder reuses a mechanism.json that is already there
(synthesis is the slow stage: ~1.5–2 min with 2 workers).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import click

from mpcmech.errors import MpcmechError

EXAMPLE = "rocker_slide_1r1t.yaml"
# The bundled example, used when the repository's examples/ folder is not beside the package
# (a wheel install): keep in sync with examples/rocker_slide_1r1t.yaml.
EXAMPLE_TEXT = """\
# A 1R1T motion: the follower rocks +-50 degrees about its axis while it slides
# 4 mm up and down along the same axis, a quarter period out of phase.
name: rocker-slide-1r1t
class: 1R1T
joint: {axis: [0, 0, 1]}
interpolation: periodic-cubic
keyframes:
  - {t: 0.00, angle_deg: 0,   translation_mm: 4}
  - {t: 0.25, angle_deg: 50,  translation_mm: 0}
  - {t: 0.50, angle_deg: 0,   translation_mm: -4}
  - {t: 0.75, angle_deg: -50, translation_mm: 0}
"""


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def _cli(args: list[str]) -> int:
    """Run one `mpcmech` command in this process; its exit code (errors printed)."""
    from mpcmech.cli import cli

    try:
        cli.main(args=args, prog_name="mpcmech", standalone_mode=False)
    except MpcmechError as exc:
        click.echo(f"mpcmech: {exc}", err=True)
        return exc.exit_code
    except click.ClickException as exc:
        exc.show()
        return 2
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
    except Exception as exc:  # noqa: BLE001 - one stage's bug must not end the demo
        click.echo(
            f"mpcmech: demo: `mpcmech {' '.join(args[:1])}` crashed: {type(exc).__name__}: {exc}",
            err=True,
        )
        return 1
    return 0


def _motion_file(out: Path) -> Path:
    src = Path(__file__).resolve().parents[1] / "examples" / EXAMPLE
    dst = out / EXAMPLE
    if src.exists():
        shutil.copyfile(src, dst)
    else:
        dst.write_text(EXAMPLE_TEXT)
    return dst


def _add_standin_tags(mech_path: Path) -> None:
    from rig.simulated.camera import example_layout

    mech = json.loads(mech_path.read_text())
    if mech.get("tags"):
        return
    tags, _ = example_layout()
    mech["tags"] = [t.to_dict() for t in tags]
    mech["tags_source"] = (
        "stand-in: rig.simulated.camera.example_layout() (the geometry "
        "stage, which places the real tag pads, is not installed)"
    )
    mech_path.write_text(json.dumps(mech))


def run_demo(
    out: Path, *, workers: int = 2, quiet: bool = False, rig_args: list[str] | None = None
) -> int:
    """Run the demo into `out`; returns the rig run's exit code (0 pass)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    echo: Callable[[str], None] = (lambda m: None) if quiet else (lambda m: click.echo(m, err=True))
    q = ["--quiet"] if quiet else []
    notes: list[str] = []

    def stage(n: int, name: str) -> float:
        echo(f"\n[{n}/6] {name}  (t = {time.monotonic() - t_start:.0f} s)")
        return time.monotonic()

    mech_path = out / "mechanism.json"
    stage(1, "synthesis: mpcmech synth")
    if mech_path.exists():
        echo(f"  reusing {mech_path} (delete it to synthesize again)")
    else:
        motion = _motion_file(out)
        code = _cli(["synth", str(motion), "-o", str(out), "--workers", str(workers)])
        if code == 3 and mech_path.exists():
            notes.append(
                "synthesis did not meet all its targets (status failed); the best mechanism is used"
            )
            echo("  note: " + notes[-1])
        elif code != 0:
            raise MpcmechError(f"demo: synthesis failed (exit {code})")

    stage(2, "printable geometry: mpcmech geometry")
    # The geometry stage makes the parts and places the tag pads (mechanism.json `tags`); on
    # today's mechanisms `mpcmech check` exits 3 (designed contacts carved away, see
    # README), which the demo reports and goes on.
    has_geometry = _available("synth.geometry_cli")
    if has_geometry:
        code = _cli(["geometry", str(out), "--no-check", *q])
        echo(f"  geometry exit code {code}")
        if code == 3:
            notes.append("mpcmech geometry: the parts fail some checks (see OUT/check.json)")
        elif code != 0:
            notes.append(f"mpcmech geometry exited {code}")
    else:
        notes.append(
            "geometry stage not installed, skipped: the rig uses the vision "
            "module's example tag layout as a labelled stand-in"
        )
        echo("  " + notes[-1])
    if not json.loads(mech_path.read_text()).get("tags"):
        _add_standin_tags(mech_path)

    stage(3, "checks: mpcmech check")
    if has_geometry:
        code = _cli(["check", str(out)])
        echo(f"  check exit code {code}")
        if code == 3:
            notes.append("mpcmech check failed (OUT/check.json says where)")
    else:
        notes.append("check stage skipped with the geometry stage")
        echo("  " + notes[-1])

    stage(4, "physics: mpcmech sim")
    if _available("sim.cli"):
        # A short physics run: the demo's budget is minutes, not the check's default periods,
        # and one gravity direction, the rig's own (upright), which the rig report compares
        # with. The three directions took 367 of the demo's 476 s (2026-12-21: on the 1R1T
        # the sim runs again with the printed follower, at a real-time factor of ~0.07).
        code = _cli(["sim", str(out), "--periods", "1", "--gravity", "0,0,-9.81", *q])
        echo(f"  sim exit code {code} (upright only; `mpcmech sim OUT` runs three directions)")
        if code not in (0, 3):
            notes.append(f"mpcmech sim exited {code}: the report has no MuJoCo prediction")
    else:
        notes.append(
            "physics stage (MuJoCo) not installed yet, skipped: the report says "
            "'no simulation found'"
        )
        echo("  " + notes[-1])

    stage(5, "simulated rig run: mpcmech rig run --sim")
    args = [
        "rig",
        "run",
        str(out),
        "--sim",
        "--direction",
        "both",
        "--rpm",
        "30",
        "--periods",
        "1",
        *(rig_args or []),
        *q,
    ]
    code = _cli(args)

    stage(6, "report")
    report = out / "rig" / "report.html"
    for n in notes:
        echo(f"  note: {n}")
    echo(f"\ndemo finished in {time.monotonic() - t_start:.0f} s; rig exit code {code}")
    click.echo(f"report: {report.resolve()}")
    return code
