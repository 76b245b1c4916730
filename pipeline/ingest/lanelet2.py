"""Lanelet2 OSM maps of exiD: lanelets, their neighbours and successors, in the recording frame.

A Lanelet2 `.osm` file is OSM XML: nodes (lat/lon), ways (node lists: lane boundaries) and
relations of type `lanelet` with a `left` and a `right` member way. Node, way and relation ids
are separate name spaces (they may collide), so each has its own table. Boundary ways may be
stored in either direction; a lanelet's bounds are turned so that both run in the driving
direction with the left bound on the driver's left.

Node positions are projected to UTM (WGS84, transverse Mercator, Krüger series to fourth order,
micrometre round trips) and shifted by the recording's (xUtmOrigin, yUtmOrigin), which is the
frame of exiD's xCenter/yCenter.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from iclpipe.errors import IclpipeError

_A = 6378137.0
_F = 1.0 / 298.257223563
_K0 = 0.9996
_E0 = 500000.0
_N = _F / (2.0 - _F)
_AA = _A / (1.0 + _N) * (1.0 + _N**2 / 4.0 + _N**4 / 64.0)
_ALPHA = (
    _N / 2 - 2 * _N**2 / 3 + 5 * _N**3 / 16 + 41 * _N**4 / 180,
    13 * _N**2 / 48 - 3 * _N**3 / 5 + 557 * _N**4 / 1440,
    61 * _N**3 / 240 - 103 * _N**4 / 140,
    49561 * _N**4 / 161280,
)
_BETA = (
    _N / 2 - 2 * _N**2 / 3 + 37 * _N**3 / 96 - _N**4 / 360,
    _N**2 / 48 + _N**3 / 15 - 437 * _N**4 / 1440,
    17 * _N**3 / 480 - 37 * _N**4 / 840,
    4397 * _N**4 / 161280,
)
_DELTA = (
    2 * _N - 2 * _N**2 / 3 - 2 * _N**3 + 116 * _N**4 / 45,
    7 * _N**2 / 3 - 8 * _N**3 / 5 - 227 * _N**4 / 45,
    56 * _N**3 / 15 - 136 * _N**4 / 35,
    4279 * _N**4 / 630,
)


def utm_zone(lon: float) -> int:
    return int((lon + 180.0) // 6.0) + 1


def _central_meridian(zone: int) -> float:
    return math.radians(zone * 6.0 - 183.0)


def utm_forward(lat: np.ndarray, lon: np.ndarray, zone: int) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 degrees -> UTM easting/northing (m), northern hemisphere."""
    phi = np.radians(np.asarray(lat, dtype=float))
    lam = np.radians(np.asarray(lon, dtype=float)) - _central_meridian(zone)
    c = 2.0 * math.sqrt(_N) / (1.0 + _N)
    t = np.sinh(np.arctanh(np.sin(phi)) - c * np.arctanh(c * np.sin(phi)))
    xi = np.arctan2(t, np.cos(lam))
    eta = np.arctanh(np.sin(lam) / np.sqrt(1.0 + t * t))
    e = eta.copy()
    n = xi.copy()
    for j, a in enumerate(_ALPHA, start=1):
        e += a * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
        n += a * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
    return _E0 + _K0 * _AA * e, _K0 * _AA * n


def utm_inverse(
    easting: np.ndarray, northing: np.ndarray, zone: int
) -> tuple[np.ndarray, np.ndarray]:
    """UTM easting/northing (m), northern hemisphere -> WGS84 degrees (lat, lon)."""
    xi = np.asarray(northing, dtype=float) / (_K0 * _AA)
    eta = (np.asarray(easting, dtype=float) - _E0) / (_K0 * _AA)
    xi_p, eta_p = xi.copy(), eta.copy()
    for j, b in enumerate(_BETA, start=1):
        xi_p -= b * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
        eta_p -= b * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
    chi = np.arcsin(np.sin(xi_p) / np.cosh(eta_p))
    phi = chi.copy()
    for j, d in enumerate(_DELTA, start=1):
        phi += d * np.sin(2 * j * chi)
    lam = _central_meridian(zone) + np.arctan2(np.sinh(eta_p), np.cos(xi_p))
    return np.degrees(phi), np.degrees(lam)


@dataclass
class Lanelet:
    id: int
    left: np.ndarray
    """(n, 2) left bound in the driving direction, recording frame (m)."""
    right: np.ndarray
    left_way: int
    right_way: int
    left_nodes: tuple[int, int]
    """First and last node ids of the left bound (after orientation)."""
    right_nodes: tuple[int, int]
    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class LaneletMap:
    path: Path
    lanelets: dict[int, Lanelet]
    left_of: dict[int, int]
    """Lanelet -> its neighbour on the left (sharing the boundary way, same direction)."""
    right_of: dict[int, int]
    successors: dict[int, list[int]]
    predecessors: dict[int, list[int]]

    def side_neighbours(self, lanelet: int, side: int) -> set[int]:
        """Neighbours on `side` (+1 left, -1 right) of the lanelet, its successors and predecessors."""
        table = self.left_of if side > 0 else self.right_of
        around = [lanelet, *self.successors.get(lanelet, []), *self.predecessors.get(lanelet, [])]
        return {table[a] for a in around if a in table}

    def polyline(self, ids: list[int]) -> np.ndarray:
        """The centrelines of `ids` joined in order (repeated joint points removed)."""
        pts = np.concatenate([self.lanelets[i].centre for i in ids])
        keep = np.ones(len(pts), bool)
        keep[1:] = np.any(np.abs(np.diff(pts, axis=0)) > 1e-9, axis=1)
        return pts[keep]


def _resample(line: np.ndarray, n: int) -> np.ndarray:
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(u, s, line[:, 0]), np.interp(u, s, line[:, 1])])


def _bad(path: Path, what: str) -> IclpipeError:
    return IclpipeError(
        f"{path}: {what}", "use the Lanelet2 .osm map shipped with the recordings (maps/lanelet2/)"
    )


def read_lanelet_map(path: str | Path, origin: tuple[float, float], zone: int) -> LaneletMap:
    """Parse a Lanelet2 OSM file into lanelets in the frame UTM - origin."""
    path = Path(path)
    try:
        return _read(path, origin, zone)
    except (KeyError, ValueError) as e:
        raise _bad(path, f"has an element without a valid id, ref, lat or lon ({e!r})") from None


def _read(path: Path, origin: tuple[float, float], zone: int) -> LaneletMap:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise _bad(path, f"is not readable OSM XML ({e})") from None
    node_ids, lats, lons = [], [], []
    for nd in root.iter("node"):
        try:
            node_ids.append(int(nd.attrib["id"]))
            lats.append(float(nd.attrib["lat"]))
            lons.append(float(nd.attrib["lon"]))
        except (KeyError, ValueError):
            raise _bad(
                path, f"node {nd.attrib.get('id', '?')} lacks a numeric id, lat or lon"
            ) from None
    east, north = utm_forward(np.array(lats), np.array(lons), zone)
    xy = {
        nid: (e - origin[0], n - origin[1]) for nid, e, n in zip(node_ids, east, north, strict=True)
    }
    ways: dict[int, list[int]] = {}
    for w in root.iter("way"):
        ways[int(w.attrib["id"])] = [int(r.attrib["ref"]) for r in w.iter("nd")]
    lanelets: dict[int, Lanelet] = {}
    for rel in root.iter("relation"):
        tags = {t.attrib.get("k"): t.attrib.get("v") for t in rel.iter("tag")}
        if tags.get("type") != "lanelet":
            continue
        rid = int(rel.attrib["id"])
        members = {
            m.attrib.get("role"): int(m.attrib["ref"])
            for m in rel.iter("member")
            if m.attrib.get("type") == "way"
        }
        if "left" not in members or "right" not in members:
            raise _bad(path, f"lanelet {rid} lacks a left or right bound")
        lw, rw = members["left"], members["right"]
        for ref in (lw, rw):
            if ref not in ways or len(ways[ref]) < 2:
                raise _bad(
                    path, f"lanelet {rid} refers to way {ref}, which is missing or has < 2 nodes"
                )
            missing = [n for n in ways[ref] if n not in xy]
            if missing:
                raise _bad(path, f"way {ref} refers to missing node {missing[0]}")
        ln, rn = list(ways[lw]), list(ways[rw])
        left = np.array([xy[n] for n in ln])
        right = np.array([xy[n] for n in rn])
        same = np.hypot(*(left[0] - right[0])) + np.hypot(*(left[-1] - right[-1]))
        flip = np.hypot(*(left[0] - right[-1])) + np.hypot(*(left[-1] - right[0]))
        if flip < same:
            right, rn = right[::-1], rn[::-1]
        n = max(len(left), len(right), 2)
        centre = 0.5 * (_resample(left, n) + _resample(right, n))
        d = centre[-1] - centre[0]
        lr = left.mean(axis=0) - right.mean(axis=0)
        if d[0] * lr[1] - d[1] * lr[0] < 0:  # the left bound is on the right: drive the other way
            left, right, ln, rn, centre = left[::-1], right[::-1], ln[::-1], rn[::-1], centre[::-1]
        lanelets[rid] = Lanelet(rid, left, right, lw, rw, (ln[0], ln[-1]), (rn[0], rn[-1]), centre)
    if not lanelets:
        raise _bad(path, "holds no lanelet relations")
    return _link(path, lanelets)


def _link(path: Path, lanelets: dict[int, Lanelet]) -> LaneletMap:
    by_right: dict[int, list[int]] = {}
    by_left: dict[int, list[int]] = {}
    for ll in lanelets.values():
        by_right.setdefault(ll.right_way, []).append(ll.id)
        by_left.setdefault(ll.left_way, []).append(ll.id)
    left_of: dict[int, int] = {}
    right_of: dict[int, int] = {}
    for ll in lanelets.values():
        d = ll.centre[-1] - ll.centre[0]
        for other in by_right.get(ll.left_way, []):
            od = lanelets[other].centre[-1] - lanelets[other].centre[0]
            if other != ll.id and float(np.dot(d, od)) > 0:
                left_of[ll.id] = other
                right_of[other] = ll.id
    starts: dict[tuple[int, int], list[int]] = {}
    for ll in lanelets.values():
        starts.setdefault((ll.left_nodes[0], ll.right_nodes[0]), []).append(ll.id)
    successors: dict[int, list[int]] = {}
    predecessors: dict[int, list[int]] = {}
    for ll in lanelets.values():
        for nxt in starts.get((ll.left_nodes[1], ll.right_nodes[1]), []):
            successors.setdefault(ll.id, []).append(nxt)
            predecessors.setdefault(nxt, []).append(ll.id)
    return LaneletMap(path, lanelets, left_of, right_of, successors, predecessors)


def project(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed lateral offset (m, positive left) of points from a polyline, and the unit tangent.

    The first and last segments extend beyond their ends, so points before or after the line
    still get a lateral offset rather than a distance to an end point.
    """
    a, b = line[:-1], line[1:]
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    rel = points[:, None, :] - a[None, :, :]
    t = np.einsum("kij,ij->ki", rel, ab) / len2
    lo = np.zeros(len(a))
    hi = np.ones(len(a))
    lo[0], hi[-1] = -np.inf, np.inf
    t = np.clip(t, lo, hi)
    foot = a[None] + t[..., None] * ab[None]
    dist2 = np.sum((points[:, None, :] - foot) ** 2, axis=2)
    k = np.argmin(dist2, axis=1)
    idx = np.arange(len(points))
    u = ab[k] / np.sqrt(len2[k])[:, None]
    off = points - foot[idx, k]
    lateral = u[:, 0] * off[:, 1] - u[:, 1] * off[:, 0]
    return lateral, u
