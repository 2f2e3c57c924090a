"""Routes for the follower's connectors through the space the driver never visits.

The issue asks for connectors "routed so that they never touch the driver during the
whole motion". The fixed route (core → the joint axis in the plate's plane → along the
axis → the next core, `parts.plate_anchor`) sweeps nothing where the follower only turns
about that axis, but the driver's own points pass the follower's axis: on the demo's
1R1T its connectors carved 283 of the 907 engaged driver contacts away, on the
carve-aware 1R1T at 10 mm/unit 482 of 1873 (2026-12-22, `SweptBody` per feature).

`ConnectorRouter` marks, in the follower frame, every place the driver visits over the
period — the engaged contacts' probes and the band bodies' points (`parts._traces`) —
and the space in front of every crest, on a voxel grid, and takes the distance
transform. A route is the cheapest 6-connected voxel path (Dijkstra; a voxel nearer
than the connector's grown radius to a visited place costs `_PENALTY` times more),
shortened to a few straight segments that keep its clearance. It is tried only
where the fixed route comes within the grown radius of an engaged contact's path or a
crest, and replaces it only if it hits fewer of those (then fewer band points; then is
shorter), measured exactly on the same points (`polyline_hits`), so a mechanism whose
fixed routes are clean keeps them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

_PENALTY = 200.0  # cost factor of a voxel the grown connector would not clear
_STEP_FRACTION = 0.5  # segment samples every h/2 when shortening a path
_BODY_STRIDE = 8


def segment_hits(pts: np.ndarray, a: np.ndarray, b: np.ndarray, r: float) -> int:
    """How many points lie within r of the segment a–b."""
    d = b - a
    s = np.clip((pts - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    return int(np.sum(np.sum((pts - a - s[:, None] * d) ** 2, axis=1) < r * r))


def polyline_hits(pts: np.ndarray, line: np.ndarray, r: float) -> int:
    """Points within r of any segment of `line` (each point counted once)."""
    if not len(pts):
        return 0
    hit = np.zeros(len(pts), bool)
    for a, b in zip(line[:-1], line[1:], strict=True):
        lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
        sel = np.flatnonzero(((pts >= lo) & (pts <= hi)).all(axis=1) & ~hit)
        if sel.size:
            d = b - a
            q = pts[sel]
            s = np.clip((q - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
            hit[sel[np.sum((q - a - s[:, None] * d) ** 2, axis=1) < r * r]] = True
    return int(hit.sum())


@dataclass
class RouteReport:
    """One connection: the route used and how it compares with the fixed one."""

    points: np.ndarray
    planned: bool  # True: the voxel route replaced the fixed one
    contact_hits: int
    crest_hits: int
    band_hits: int
    fixed_contact_hits: int
    fixed_crest_hits: int
    fixed_band_hits: int
    length_mm: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "points_mm": np.round(self.points, 3).tolist(),
            "planned": self.planned,
            "contact_hits": self.contact_hits,
            "crest_hits": self.crest_hits,
            "band_hits": self.band_hits,
            "fixed_route": {
                "contact_hits": self.fixed_contact_hits,
                "crest_hits": self.fixed_crest_hits,
                "band_hits": self.fixed_band_hits,
            },
            "length_mm": round(self.length_mm, 2),
        }


def _length(line: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())


class ConnectorRouter:
    """Routes between follower points that keep `radius_mm` off every visited place.

    contact: follower-frame points of the engaged driver contacts over the period (their
    carve probes); body: of the driver's band bodies; crest: the space in front of every
    crest (a connector there buries c2). All (M,3), mm. `radius_mm`: the connector's
    radius grown by the clearance. `lo`, `hi`: the box the routes may use; `voxel_mm`."""

    def __init__(
        self,
        contact: np.ndarray,
        body: np.ndarray,
        crest: np.ndarray,
        radius_mm: float,
        lo: np.ndarray,
        hi: np.ndarray,
        voxel_mm: float = 1.0,
    ) -> None:
        self.contact, self.crest = contact, crest
        # band hits only rank routes that tie on contacts and crests: every 8th point
        # (the band bodies' traces are millions of points, 4 s of hit counts on the 3R)
        self.body = body[::_BODY_STRIDE]
        self.r = float(radius_mm)
        h = float(voxel_mm)
        self.h = h
        self.lo = np.asarray(lo, float)
        self.shape = tuple(int(v) for v in np.ceil((np.asarray(hi) - self.lo) / h).astype(int) + 1)
        occupied = np.zeros(self.shape, bool)
        for pts in (contact, body, crest):
            idx = np.rint((pts - self.lo) / h).astype(np.int64)
            ok = ((idx >= 0) & (idx < self.shape)).all(axis=1)
            i = idx[ok]
            occupied[i[:, 0], i[:, 1], i[:, 2]] = True
        # distance from a voxel centre to the nearest occupied voxel centre, less the
        # half-diagonal (an obstacle point lies anywhere in its voxel): a lower bound
        self.clear = ndimage.distance_transform_edt(~occupied) * h - 0.5 * np.sqrt(3.0) * h
        self._graph: csr_matrix | None = None

    def clearance_at(self, pts: np.ndarray) -> np.ndarray:
        """Lower bound of the distance from points (M,3) to the nearest visited place;
        −inf outside the grid."""
        idx = np.rint((pts - self.lo) / self.h).astype(np.int64)
        ok = ((idx >= 0) & (idx < self.shape)).all(axis=1)
        out = np.full(len(pts), -np.inf)
        i = idx[ok]
        out[ok] = self.clear[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def _build_graph(self) -> csr_matrix:
        n = int(np.prod(self.shape))
        ids = np.arange(n).reshape(self.shape)
        cost = np.where(self.clear >= self.r, 1.0, _PENALTY) * self.h
        rows, cols, w = [], [], []
        for ax in range(3):
            a = np.take(ids, np.arange(self.shape[ax] - 1), axis=ax).ravel()
            b = np.take(ids, np.arange(1, self.shape[ax]), axis=ax).ravel()
            ca, cb = cost.ravel()[a], cost.ravel()[b]
            rows += [a, b]
            cols += [b, a]
            w += [cb, ca]  # entering a voxel costs that voxel's cost
        return csr_matrix(
            (np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        )

    def _voxel(self, p: np.ndarray) -> int:
        idx = np.clip(np.rint((p - self.lo) / self.h).astype(int), 0, np.array(self.shape) - 1)
        return int(np.ravel_multi_index(tuple(idx), self.shape))

    def _segment_clear(self, a: np.ndarray, b: np.ndarray) -> float:
        m = max(2, int(np.ceil(np.linalg.norm(b - a) / (_STEP_FRACTION * self.h))) + 1)
        s = np.linspace(0.0, 1.0, m)[:, None]
        return float(self.clearance_at(a + s * (b - a)).min())

    def _shorten(self, path: np.ndarray) -> np.ndarray:
        """Fewest straight segments through `path`'s points, each no closer to a visited
        place than the path it replaces (or than the needed radius)."""
        out = [path[0]]
        i, last = 0, len(path) - 1
        own = self.clearance_at(path)
        while i < last:
            j = last
            while j > i + 1:
                need = min(self.r, float(own[i : j + 1].min()))
                if self._segment_clear(path[i], path[j]) >= need:
                    break
                j -= 1
            out.append(path[j])
            i = j
        return np.asarray(out)

    def plan(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The cheapest voxel path from a to b, shortened; a and b themselves at its ends."""
        if self._graph is None:
            self._graph = self._build_graph()
        s, t = self._voxel(a), self._voxel(b)
        _, pred = dijkstra(self._graph, indices=s, return_predecessors=True)
        chain = [t]
        while chain[-1] != s and pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        if chain[-1] != s:
            return np.array([a, b])
        idx = np.array(np.unravel_index(np.array(chain[::-1]), self.shape)).T
        path = self.lo + idx * self.h
        path[0], path[-1] = a, b
        return self._shorten(path)

    def hits(self, line: np.ndarray) -> tuple[int, int, int]:
        """(engaged-contact, crest, band) points within the grown radius of `line` (band:
        of every `_BODY_STRIDE`-th point)."""
        return (
            polyline_hits(self.contact, line, self.r),
            polyline_hits(self.crest, line, self.r),
            polyline_hits(self.body, line, self.r),
        )

    def route(self, fixed: np.ndarray) -> RouteReport:
        """The better of the fixed polyline and a planned route between its ends."""
        fc, fr, fb = self.hits(fixed)
        best, planned, hc = fixed, False, (fc, fr, fb)
        # only where the fixed route costs designed contacts or crests: a route that only
        # grazes band bodies is left (the driver's links and re-attachment handle those,
        # and on the passing carve-aware 1R a planned route moved a thin place onto it)
        if fc + fr > 0:
            cand = self.plan(fixed[0], fixed[-1])
            cc, cr, cb = self.hits(cand)
            if (cc + cr, cb, _length(cand)) < (fc + fr, fb, _length(fixed)):
                best, planned, hc = cand, True, (cc, cr, cb)
        return RouteReport(best, planned, *hc, fc, fr, fb, _length(best))
