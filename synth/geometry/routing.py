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
_KEEPOUT_PENALTY = 1.0e4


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
    radius grown by the clearance. `lo`, `hi`: the box the routes may use; `voxel_mm`.
    `body_penalties`: the cost factors of a voxel near the band bodies' traces alone
    (their uncarved sections, which pass through the follower's own plates wherever the
    carve takes them away: on figure_eight_3r at 20 mm/unit every point of one plate lay
    within the grown radius of one), one route planned with each; by default the
    contacts' only.
    `keepout`: points the routes keep off but that no hit count includes (the joint's
    socket or bore, which the joint cut takes out of the follower again). `reserved`:
    points of the driver's links over the period (3R, `parts.reserved_link_traces`): a
    route through them would cut a band off the hub, so they count as contact hits."""

    def __init__(
        self,
        contact: np.ndarray,
        body: np.ndarray,
        crest: np.ndarray,
        radius_mm: float,
        lo: np.ndarray,
        hi: np.ndarray,
        voxel_mm: float = 1.0,
        keepout: np.ndarray | None = None,
        reserved: np.ndarray | None = None,
        body_penalties: tuple[float, ...] = (_PENALTY,),
    ) -> None:
        self.contact, self.crest = contact, crest
        self.reserved = np.zeros((0, 3)) if reserved is None else reserved
        # band hits only rank routes that tie on contacts and crests: every 8th point
        # (the band bodies' traces are millions of points, 4 s of hit counts on the 3R)
        self.body = body[::_BODY_STRIDE]
        self.r = float(radius_mm)
        h = float(voxel_mm)
        self.h = h
        self.lo = np.asarray(lo, float)
        self.shape = tuple(int(v) for v in np.ceil((np.asarray(hi) - self.lo) / h).astype(int) + 1)
        # distance from a voxel centre to the nearest occupied voxel centre, less the
        # half-diagonal (an obstacle point lies anywhere in its voxel): a lower bound
        self.clear = self._distance([contact, body, crest, self.reserved])
        # the band bodies' traces alone, where they may cost less than the rest
        self.body_penalties = tuple(float(p) for p in body_penalties)
        self.hard_clear = (
            self._distance([contact, crest, self.reserved])
            if any(p != _PENALTY for p in self.body_penalties)
            else self.clear
        )
        self.keep_clear = self._distance([np.zeros((0, 3)) if keepout is None else keepout])
        self._graphs: dict[float, csr_matrix] = {}  # per body penalty
        # (body penalty, target voxel) → (costs, predecessors) of its Dijkstra tree
        self._trees: dict[tuple[float, int], tuple[np.ndarray, np.ndarray]] = {}

    def _cells(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel indices (M,3) of points (M,3), and which of them lie in the grid."""
        idx = np.rint((pts - self.lo) / self.h).astype(np.int64)
        return idx, ((idx >= 0) & (idx < self.shape)).all(axis=1)

    def _distance(self, clouds: list[np.ndarray]) -> np.ndarray:
        occupied = np.zeros(self.shape, bool)
        for pts in clouds:
            idx, ok = self._cells(pts)
            i = idx[ok]
            occupied[i[:, 0], i[:, 1], i[:, 2]] = True
        if not occupied.any():
            return np.full(self.shape, np.inf)
        return ndimage.distance_transform_edt(~occupied) * self.h - 0.5 * np.sqrt(3.0) * self.h

    def clearance_at(self, pts: np.ndarray, grid: np.ndarray | None = None) -> np.ndarray:
        """Lower bound of the distance from points (M,3) to the nearest visited place
        (`grid`: another distance grid, e.g. `keep_clear`); −inf outside the grid."""
        g = self.clear if grid is None else grid
        idx, ok = self._cells(pts)
        out = np.full(len(pts), -np.inf)
        i = idx[ok]
        out[ok] = g[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def _graph(self, body_penalty: float) -> csr_matrix:
        if body_penalty not in self._graphs:
            self._graphs[body_penalty] = self._build_graph(body_penalty)
        return self._graphs[body_penalty]

    def _build_graph(self, body_penalty: float) -> csr_matrix:
        n = int(np.prod(self.shape))
        ids = np.arange(n).reshape(self.shape)
        cost = np.where(self.hard_clear >= self.r, 1.0, _PENALTY)
        cost = np.where((self.clear < self.r) & (cost == 1.0), body_penalty, cost) * self.h
        # the keep-out (the joint) is as good as closed: a route only enters it at its end
        cost = np.where(self.keep_clear >= self.r, cost, _KEEPOUT_PENALTY * self.h)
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

    def _bad_length(self, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
        """Lengths of the segment a–b (mm, sampled every h/2) nearer than the grown radius
        to the keep-out and to a visited place."""
        length = float(np.linalg.norm(b - a))
        m = max(2, int(np.ceil(length / (_STEP_FRACTION * self.h))) + 1)
        q = a + np.linspace(0.0, 1.0, m)[:, None] * (b - a)
        keep = float(np.mean(self.clearance_at(q, self.keep_clear) < self.r)) * length
        return keep, float(np.mean(self.clearance_at(q) < self.r)) * length

    def _shorten(self, path: np.ndarray) -> np.ndarray:
        """Fewest straight segments through `path`'s points, each running no farther
        inside the grown radius of a visited place than the stretch of path it replaces
        (a path that must cross such a place near its ends, out of a plate, does not
        license a shortcut through another one)."""
        out = [path[0]]
        i, last = 0, len(path) - 1

        def cum(grid: np.ndarray | None) -> np.ndarray:  # cum[j+1] − cum[i]: path i..j
            bad = (self.clearance_at(path, grid) < self.r).astype(float) * self.h
            return np.concatenate([[0.0], np.cumsum(bad)])

        ck, cv = cum(self.keep_clear), cum(None)
        while i < last:
            j = last
            while j > i + 1:
                keep, visited = self._bad_length(path[i], path[j])
                if keep <= ck[j + 1] - ck[i] + 1e-9 and visited <= cv[j + 1] - cv[i] + 1e-9:
                    break
                j -= 1
            out.append(path[j])
            i = j
        return np.asarray(out)

    def plan(self, a: np.ndarray, b: np.ndarray, body_penalty: float = _PENALTY) -> np.ndarray:
        """The cheapest voxel path from a to b, shortened; a and b themselves at its ends."""
        s, t = self._voxel(a), self._voxel(b)
        _, pred = dijkstra(self._graph(body_penalty), indices=s, return_predecessors=True)
        chain = [t]
        while chain[-1] != s and pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        if chain[-1] != s:
            return np.array([a, b])
        idx = np.array(np.unravel_index(np.array(chain[::-1]), self.shape)).T
        path = self.lo + idx * self.h
        path[0], path[-1] = a, b
        return self._shorten(path)

    def plan_from_any(
        self, starts: np.ndarray, b: np.ndarray, body_penalty: float = _PENALTY
    ) -> np.ndarray:
        """The cheapest voxel path to b from whichever of `starts` (M,3) is cheapest to
        leave from (e.g. any point of a plate), shortened; that start and b at its ends.
        One Dijkstra tree per target, kept: all of a 3R's connectors end at the pivot."""
        t = self._voxel(b)
        key = (body_penalty, t)
        if key not in self._trees:
            # entering a voxel costs that voxel: grown from b, the path costs are those of
            # the reversed paths up to their two end voxels
            self._trees[key] = dijkstra(
                self._graph(body_penalty), indices=t, return_predecessors=True
            )
        dist, pred = self._trees[key]
        idx = np.clip(np.rint((starts - self.lo) / self.h).astype(int), 0, np.array(self.shape) - 1)
        ids = np.ravel_multi_index(tuple(idx.T), self.shape)  # `_voxel` of each start
        j = int(np.argmin(dist[ids]))
        if not np.isfinite(dist[ids[j]]):
            return np.array([starts[0], b])
        chain = [int(ids[j])]
        while chain[-1] != t and pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        idx = np.array(np.unravel_index(np.array(chain), self.shape)).T
        path = self.lo + idx * self.h
        path[0], path[-1] = starts[j], b
        return self._shorten(path)

    def hits(self, line: np.ndarray) -> tuple[int, int, int]:
        """(engaged-contact and reserved, crest, band) points within the grown radius of
        `line` (band: of every `_BODY_STRIDE`-th point)."""
        return (
            polyline_hits(self.contact, line, self.r) + polyline_hits(self.reserved, line, self.r),
            polyline_hits(self.crest, line, self.r),
            polyline_hits(self.body, line, self.r),
        )

    def route(self, fixed: np.ndarray, starts: np.ndarray | None = None) -> RouteReport:
        """The better of the fixed polyline and a planned route between its ends (with
        `starts`: from the cheapest of those points to the fixed route's end)."""
        fc, fr, fb = self.hits(fixed)
        best, planned, hc = fixed, False, (fc, fr, fb)
        # only where the fixed route costs designed contacts or crests: a route that only
        # grazes band bodies is left (the driver's links and re-attachment handle those,
        # and on the passing carve-aware 1R a planned route moved a thin place onto it)
        if fc + fr > 0:
            for penalty in self.body_penalties:
                if starts is None:
                    cand = self.plan(fixed[0], fixed[-1], penalty)
                else:
                    cand = self.plan_from_any(starts, fixed[-1], penalty)
                cc, cr, cb = self.hits(cand)
                if (cc + cr, cb, _length(cand)) < (hc[0] + hc[1], hc[2], _length(best)):
                    best, planned, hc = cand, True, (cc, cr, cb)
        return RouteReport(best, planned, *hc, fc, fr, fb, _length(best))
