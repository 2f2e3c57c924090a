"""synth.reach: a contact whose band material the follower's sweep closes in is not reached.

The follower is one ridge loop (a circle of 20 mm radius, its plate a ring web with a hub
at the core) and the driver turns about z, so in the driver frame the loop sweeps a surface
of revolution. Stood upright (the loop's plane holds the axis) it sweeps a torus that walls
in everything inside its tube; laid flat it sweeps an annulus that walls in nothing."""

from __future__ import annotations

import numpy as np
import pytest

from synth.mechanism_io import PairSamples
from synth.reach import CLOSED_IN, NO_MATERIAL, REACHED, contact_reach

N = 24  # 15° steps: the sweep between two samples must be filled in (pose substeps)
CORE = np.array([60.0, 0.0, 0.0])


def _pair(upright: bool, c1: np.ndarray, n1: np.ndarray) -> PairSamples:
    a = 2 * np.pi * np.arange(N) / N
    u, v = np.cos(a), np.sin(a)
    e2 = np.array([0.0, 0.0, 1.0]) if upright else np.array([0.0, 1.0, 0.0])
    e1 = np.array([1.0, 0.0, 0.0])
    radial = u[:, None] * e1 + v[:, None] * e2
    c2 = CORE + 20.0 * radial
    t2 = -v[:, None] * e1 + u[:, None] * e2
    t1 = np.tile([0.0, 1.0, 0.0], (N, 1))
    return PairSamples(
        t=np.arange(N) / N,
        c2=c2,
        n2=-radial,  # into the follower: towards the loop's core
        t2=t2,
        c1=c1,
        n1=n1,
        t1=t1,
        p=c2,
        n=-radial,
        z_band=(-20.0, 20.0),
    )


def _driver_to_follower() -> np.ndarray:
    # the driver turns once about z; the follower stays put
    th = -2 * np.pi * np.arange(N) / N
    g = np.tile(np.eye(4), (N, 1, 1))
    g[:, 0, 0], g[:, 0, 1] = np.cos(th), -np.sin(th)
    g[:, 1, 0], g[:, 1, 1] = np.sin(th), np.cos(th)
    return g


def _contacts() -> tuple[np.ndarray, np.ndarray]:
    """Even samples: a contact inside the upright loop's tube, 10 mm above its core (the
    band 4 mm behind it runs down to 6 mm, clear of the hub disc's 3.7 mm and of the ring
    web from 15.4 mm out); odd samples: a contact outside every sweep."""
    c1 = np.where(np.arange(N)[:, None] % 2 == 0, CORE + [0.0, 0.0, 10.0], [100.0, 0.0, 0.0])
    n1 = np.where(np.arange(N)[:, None] % 2 == 0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    return c1, n1


@pytest.mark.parametrize("upright", [True, False])
def test_a_torus_swept_by_an_upright_loop_closes_in_the_band_inside_it(upright: bool) -> None:
    c1, n1 = _contacts()
    r = contact_reach([_pair(upright, c1, n1)], _driver_to_follower(), ring=True)
    inside, outside = r.status[0, 0::2], r.status[0, 1::2]
    assert (outside == REACHED).all()
    if upright:
        assert (inside == CLOSED_IN).all()
        assert r.enclosed_fraction[0] == pytest.approx(0.5)
    else:
        assert (inside == REACHED).all()
        assert r.enclosed_fraction[0] == 0.0


def test_band_material_under_the_sweep_is_no_material() -> None:
    """A contact on the hub disc's path (the core circle of the torus): its band material
    is where the follower passes, so there is nothing to join."""
    c1, n1 = _contacts()
    c1[0::2] = CORE + [0.0, 0.0, 1.0]
    r = contact_reach([_pair(True, c1, n1)], _driver_to_follower(), ring=True)
    assert (r.status[0, 0::2] == NO_MATERIAL).all()
    assert (r.status[0, 1::2] == REACHED).all()
