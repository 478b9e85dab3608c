"""The scene as the offline compiler reads it: a keypoint table's objects, their parts and
grounded surface points, what a phrase names, and the geometry its programs are built on (how
high an object reaches, what stands in a carry's way, which way a drawer slides out).

Keypoints are world metres; directions are horizontal unit vectors in the suite's frame
(`directions`). Nothing here writes reward source: `vls.rewards.compiler` does.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from vls.rewards.program import Keypoint
from vls.rewards.sandbox import RewardProgramError

# Meta-World's frame: the viewer's "front" side faces -y (the robot's side), the robot reaches
# ahead along +y
FRONT, AHEAD = (0.0, -1.0), (0.0, 1.0)
COLOURS = ("red", "blue", "pink", "green", "yellow", "orange", "purple", "black", "white", "grey")
SYNONYMS = {"block": "cube", "box": "cube", "brick": "cube", "puck": "puck", "light": "switch",
            "target": "goal",
            "toggle": "switch", "knob": "handle", "bin": "bowl", "container": "bowl",
            "slider": "window"}
STOP = {"the", "a", "an", "it", "that", "this", "of", "to", "please", "object"}
# Objects wider than a hand's opening are taken by the rim or edge, not at their centre: the
# grasp stage accepts the hand anywhere within this horizontal radius (metres, about the
# object's own: a kitchen bowl is 12-15 cm across, a plate 20) of the object's centre keypoint
WIDE = {"bowl": 0.06, "plate": 0.09}
# A tall object is grasped with the finger pads (about 2 cm long) TOP_M (metres) below its
# visible top: on its upper part with a centimetre and a half to spare, the palm clear of the top
TOP_M = 0.025
# A narrow object (one the open hand spans) is grasped where the hand is within SHUT_M (metres,
# horizontally and in height) of its keypoint: about half a finger pad's length, and the
# distance within which the fingers may start to close (`gripper_open_until_near`'s default)
SHUT_M = 0.02
# ... and a flat one where the pads' lower edge comes PAD_OVERLAP_M (metres) under its top: a
# pad on its top edge alone slips off
PAD_OVERLAP_M = 0.008
# A drawer's face is seen as a line where its grounded points spread over FACE_SPREAD_M
# (metres, RMS) along it and less than FACE_FLAT of that (in second moments) across it
FACE_SPREAD_M, FACE_FLAT = 0.01, 0.05
# "the front of Y": o is set down GAP_M (metres) clear of Y's farthest surface point on that
# side; a table without surface points (the oracle's) takes SIDE_M as an object's half size
GAP_M, SIDE_M = 0.02, 0.05
# A carried object's bottom passes CLEAR_M (metres) over the top of whatever stands in its way
# to the target (`Scene.clearance`): carried at the lift's 4 cm, a bowl going to the stove
# met the wine rack's panel and was held against it for 22 chunks (goal dev seed 1020)
CLEAR_M = 0.02


class CompileError(RewardProgramError):
    """The instruction or keypoint table cannot be compiled; the message lists what is known."""


@dataclass(frozen=True)
class Target:
    expr: str  # where the carried object's centre goes, a point expression over kp
    ref: Keypoint  # the keypoint it is placed on or beside
    xyz: tuple[float, float, float]  # that point now, world metres


def _singular(w: str) -> str:
    """"cookies" -> "cookie", "plates" -> "plate" (not "glass", "its")."""
    return w[:-1] if len(w) > 3 and w.endswith("s") and not w.endswith("ss") else w


def _words(text: str) -> list[str]:
    return [SYNONYMS.get(w, w) for w in (_singular(w) for w in re.findall(r"[a-z]+", text.lower()))
            if w not in STOP]


def _flat(a: Sequence[float], b: Sequence[float]) -> float:
    """Horizontal distance, metres."""
    return ((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5


def _off_segment(p: Sequence[float], a: Sequence[float], b: Sequence[float]) -> float:
    """Horizontal distance from p to the segment a-b, metres (0: between them)."""
    ux, uy = b[0] - a[0], b[1] - a[1]
    n2 = ux * ux + uy * uy
    t = 0.0 if n2 < 1e-12 else min(1.0, max(0.0, ((p[0] - a[0]) * ux + (p[1] - a[1]) * uy) / n2))
    return _flat(p, (a[0] + t * ux, a[1] + t * uy))


def _beside(p: Sequence[float], a: Sequence[float], b: Sequence[float]) -> float:
    """Horizontal distance from p to the line a-b where p lies beside the segment (its foot
    strictly between a and b), metres; infinite where it lies behind a or beyond b."""
    ux, uy = b[0] - a[0], b[1] - a[1]
    n2 = ux * ux + uy * uy
    t = -1.0 if n2 < 1e-12 else ((p[0] - a[0]) * ux + (p[1] - a[1]) * uy) / n2
    return _off_segment(p, a, b) if 0.0 < t < 1.0 else float("inf")

def unit(v: Sequence[float], name: str) -> tuple[float, float]:
    if len(v) != 2 or not all(isinstance(x, int | float) and abs(x) < float("inf") for x in v):
        raise CompileError(f"{name} must be two finite numbers, not zero: {v!r}")
    n = (float(v[0]) ** 2 + float(v[1]) ** 2) ** 0.5
    if n < 1e-6:
        raise CompileError(f"{name} must be two finite numbers, not zero: {v!r}")
    return float(v[0]) / n, float(v[1]) / n


def directions(front: Sequence[float] = FRONT, ahead: Sequence[float] = AHEAD
               ) -> dict[str, tuple[float, float, float]]:
    """The direction words as world unit vectors. `front`: the horizontal direction the
    scene's front faces (towards its viewer); "right" is the viewer's, who looks along -front.
    `ahead`: the robot's forward direction, away from its base."""
    (fx, fy), (ax, ay) = unit(front, "front"), unit(ahead, "ahead")
    right = (-fy, fx, 0.0)  # the viewer looks along (-fx, -fy): its right is that turned cw
    words = {"left": (-right[0], -right[1], 0.0), "right": right, "front": (fx, fy, 0.0),
            "behind": (-fx, -fy, 0.0), "forward": (ax, ay, 0.0), "away": (ax, ay, 0.0),
            "backward": (-ax, -ay, 0.0), "back": (-ax, -ay, 0.0), "toward": (-ax, -ay, 0.0),
            "up": (0.0, 0.0, 1.0), "down": (0.0, 0.0, -1.0)}
    return {w: tuple(x + 0.0 for x in v) for w, v in words.items()}  # -0.0 -> 0.0


def _along(p: Sequence[float], d: Sequence[float]) -> float:
    return p[0] * d[0] + p[1] * d[1]


def grasp_radius(label: str) -> float:
    return max((r for noun, r in WIDE.items() if noun in _words(label)), default=0.0)


class Scene:
    def __init__(self, keypoints: Sequence[Keypoint], front: Sequence[float] = FRONT,
                 ahead: Sequence[float] = AHEAD, pad_below: float | None = None) -> None:
        self.kps = list(keypoints)
        self.dirs = directions(front, ahead)
        self.pad_below = pad_below  # the robot's finger pads under its tool centre (metres)

    def labels(self) -> str:
        return ", ".join(repr(k.label) for k in self.kps)

    def matches(self, phrase: str) -> list[Keypoint]:
        """Keypoints whose label shares the most words with the phrase (all colour words must
        agree)."""
        want = set(_words(phrase))
        if not want:
            return []
        scored = []
        for k in self.kps:
            have = set(_words(k.label))
            colours = want & set(COLOURS)
            if colours and not colours <= have:
                continue
            score = len(want & have)
            if score:
                scored.append((score, k))
        if not scored:
            return []
        best = max(s for s, _ in scored)
        scored = [k for s, k in scored if s == best]
        # among equals the closest names win: "red cube" over "red cube 2" (a grounded table
        # lists an object's centre under its label and its surface points numbered)
        extra = {k.id: len(set(_words(k.label)) - want) for k in scored}
        return [k for k in scored if extra[k.id] == min(extra.values())]

    def resolve(self, phrase: str) -> Keypoint:
        phrase = phrase.strip().lower()
        m = re.match(r"(?:the\s+)?(middle|centre|center)\s+(.+)", phrase)
        if m:  # the one between the others, left to right
            cands = sorted(self._need(m.group(2)), key=lambda k: _along(k.xyz, self.dirs["right"]))
            if len(cands) % 2 == 0:
                raise CompileError(f"no single middle one among {len(cands)} "
                                   f"{m.group(2)!r}: keypoints: {self.labels()}")
            return cands[len(cands) // 2]
        m = re.match(r"(?:the\s+)?(leftmost|rightmost|frontmost|farthest|nearest|closest)\s+(.+)",
                     phrase)
        if m:
            cands = self._need(m.group(2))
            d = self.dirs[{"leftmost": "left", "rightmost": "right", "frontmost": "front",
                           "farthest": "away", "nearest": "toward", "closest": "toward"}[
                m.group(1)]]
            return max(cands, key=lambda k: _along(k.xyz, d))
        m = re.match(r"(.+?)\s+(not between|between)\s+(.+?)\s+and\s+(.+)", phrase)
        if m:  # the one nearest (farthest from) the segment joining them, seen from above
            cands = self._need(m.group(1))
            a, b = self.resolve(m.group(3)), self.resolve(m.group(4))
            cands = [k for k in cands if k.id not in (a.id, b.id)]
            if not cands:
                raise CompileError(f"nothing but {a.label!r} and {b.label!r} matches "
                                   f"{m.group(1)!r}; keypoints: {self.labels()}")
            far = m.group(2) == "not between"
            return (max if far else min)(cands, key=lambda k: _off_segment(k.xyz, a.xyz, b.xyz))
        m = re.match(r"(.+?)\s+(on the top of|on top of|on|in the \w+ (?:layer|drawer|shelf) of"
                     r"|inside|in|from|at)\s+(?:the\s+)?(?!(?:left|right|front|back)\b)(.+)",
                     phrase)
        if m and len(self.matches(m.group(1))) > 1:  # on / in / from a place
            cands = self._need(m.group(1))
            ref = self.resolve(m.group(3))
            level = re.match(r"in the (\w+) (?:layer|drawer)", m.group(2))
            if level:  # the drawer itself where the scene lists a cabinet's drawers
                ref = self.find(f"{m.group(3)} {level.group(1)} drawer") or ref
            cands = [k for k in cands if k.id != ref.id]
            if m.group(2).startswith("on"):  # resting on it: above its centre, nearest over it
                above = [k for k in cands if k.xyz[2] > ref.xyz[2]]
                return min(above or cands, key=lambda k: _flat(k.xyz, ref.xyz))
            return min(cands, key=lambda k: sum((a - b) ** 2 for a, b in zip(  # in / from / at
                k.xyz, ref.xyz, strict=True)))
        m = re.match(r"(.+?)\s+(left of|right of|in front of|behind|nearest to|closest to|"
                     r"next to|beside|near)\s+(.+)", phrase)
        if m:
            cands = self._need(m.group(1))
            ref = self.resolve(m.group(3))
            cands = [k for k in cands if k.id != ref.id]
            rel = m.group(2)
            side = {"left of": "left", "right of": "right", "in front of": "front",
                    "behind": "behind"}.get(rel)
            if side is not None:
                d = self.dirs[side]
                cands = [k for k in cands if _along(k.xyz, d) > _along(ref.xyz, d)]
            if not cands:
                noun, ref_name = (re.sub(r"^(?:the|a|an)\s+", "", g) for g in m.group(1, 3))
                raise CompileError(f"no {noun!r} is {rel} {ref_name!r}; "
                                   f"keypoints: {self.labels()}")
            return min(cands, key=lambda k: sum((a - b) ** 2 for a, b in zip(
                k.xyz, ref.xyz, strict=True)))
        cands = self._need(phrase)
        if len(cands) > 1:
            raise CompileError(f"{phrase!r} is ambiguous: it matches "
                               f"{', '.join(repr(k.label) for k in cands)}; name it by colour or "
                               "relation (e.g. 'the cube left of the drawer')")
        return cands[0]

    def _need(self, phrase: str) -> list[Keypoint]:
        cands = self.matches(phrase)
        if not cands:
            raise CompileError(f"nothing in the scene matches {phrase!r}; keypoints: "
                               f"{self.labels()}")
        return cands

    def half_height(self, obj: Keypoint) -> float:
        """How far (metres) the highest of the object's grounded surface points lies over its
        keypoint, the centre of its visible box: half its height. 0 for a table without
        surface points (the oracle's)."""
        return max(0.0, max((k.xyz[2] for k in self.parts(obj)), default=obj.xyz[2])
                   - obj.xyz[2])

    def parts(self, obj: Keypoint) -> list[Keypoint]:
        """The object's grounded surface points ("<label> point N"); none in an oracle table."""
        return [k for k in self.kps if k.label.startswith(f"{obj.label} point ")]

    def reach_along(self, obj: Keypoint, d: Sequence[float]) -> float | None:
        """How far (metres) the object's surface points reach from its keypoint along the
        horizontal direction d; None without surface points."""
        out = [_along([a - b for a, b in zip(k.xyz, obj.xyz, strict=True)], d)
               for k in self.parts(obj)]
        return max(out) if out else None

    def half_width(self, obj: Keypoint) -> float:
        """The object's horizontal radius (metres): its farthest surface point from its keypoint,
        at least a wide object's (`WIDE`) radius; SIDE_M without surface points."""
        out = [_flat(k.xyz, obj.xyz) for k in self.parts(obj)]
        return max(max(out, default=SIDE_M), grasp_radius(obj.label))

    def kin(self, obj: Keypoint) -> list[Keypoint]:
        """The object with its parts and their points: every keypoint whose label is its label
        or begins with it ("wooden cabinet 1 top drawer handle" is the cabinet's)."""
        return [k for k in self.kps if k.label == obj.label
                or k.label.startswith(f"{obj.label} ")]

    def top(self, obj: Keypoint) -> float:
        """How high (world z, metres) the object reaches: its highest grounded point, or, for a
        whole object (not a part), the top of its visible box, as far above its keypoint (the
        box's centre) as its bottom lies below. The surface points are clusters' members, not
        its extremes (a wine rack's highest lay 14 cm under where a carried bowl met it). Its
        bottom: the highest point of a lower object under it (one with a point within its
        half width: a bowl on a cabinet), else the scene's lowest point (the table)."""
        high = max(k.xyz[2] for k in self.kin(obj))
        if obj not in self._whole():
            return high
        half = self.half_width(obj)
        under = [max(p.xyz[2] for p in self.kin(k)) for k in self._whole()
                 if k.label != obj.label and k.xyz[2] < obj.xyz[2]
                 and any(_flat(p.xyz, obj.xyz) < half for p in self.kin(k))]
        bottom = max([min(k.xyz[2] for k in self.kps), *under])
        return max(high, 2 * obj.xyz[2] - bottom)

    def _whole(self) -> list[Keypoint]:
        """The whole objects' keypoints: not a surface point, not a part of another object."""
        return [k for k in self.kps if " point " not in f"{k.label} "
                and not any(k.label.startswith(f"{w.label} ") for w in self.kps)]

    def clearance(self, obj: Keypoint, goal: Target) -> float | None:
        """The height (world z, metres) of `obj`'s centre at which its bottom (half its height
        under the centre) passes CLEAR_M over every whole object in its way to the goal: one
        with a point beside the straight horizontal line from its keypoint to the goal (not
        behind its start or beyond its end: a cabinet the bowl starts in front of and is
        carried away from), within `obj`'s half width and CLEAR_M of it. The goal's keypoint,
        what holds it (a drawer's cabinet) and what the object stands on or in (a point under
        its footprint: a cookie box, a drawer's cabinet) are not in its way. None when nothing
        is."""
        half = self.half_width(obj)
        tops = [self.top(k) for k in self._whole()
                if k.label != obj.label and k.label != goal.ref.label
                and not goal.ref.label.startswith(f"{k.label} ")
                and not any(_flat(p.xyz, obj.xyz) < half for p in self.kin(k))
                and any(_beside(p.xyz, obj.xyz, goal.xyz) < half + CLEAR_M
                        for p in self.kin(k))]
        if not tops:
            return None
        return max(tops) + CLEAR_M + self.half_height(obj)

    def shut_height(self, obj: Keypoint) -> float:
        """How far over or under its keypoint (metres) the hand may shut on a narrow object:
        SHUT_M, or, where the robot's pads are known (`pad_below`), at most so high that their
        lower edge comes PAD_OVERLAP_M under the object's top (and at least `pad_below`): the
        pads then close on its side, not over its top. LIBERO's cream cheese is 1.8 cm tall; the
        hand shut 1.0-1.3 cm over its centre, the pads met 3 mm of it, and it closed on nothing
        three times (goal, `position`, dev seed 1020)."""
        if self.pad_below is None:
            return SHUT_M
        return min(SHUT_M, max(self.pad_below,
                             self.half_height(obj) - PAD_OVERLAP_M + self.pad_below))

    def grasp_raise(self, obj: Keypoint) -> float:
        """How far over its keypoint (metres) a narrow object is grasped: TOP_M below its top,
        where that is above the keypoint (a tall bottle's keypoint lies 8 cm under its top,
        and the hand, coming from above, stopped with its palm on the top); 0 for objects
        shorter than that."""
        return max(0.0, self.half_height(obj) - TOP_M)

    def pull_direction(self, body: Keypoint | None, handle: Keypoint,
                       default: Sequence[float]) -> tuple[float, ...]:
        """The horizontal unit vector a drawer slides out along, from the furniture it belongs
        to (the whole object whose label begins its label: "wooden cabinet 1" for "wooden
        cabinet 1 middle drawer"): at right angles to the line its closed drawers' faces lie
        on (`_face_line`), out of the furniture's centre; where no face is seen as a line,
        from that centre to its drawers (summed); without furniture, from the drawer's body to
        its handle (`_direction_of`). The grounded handle and body keypoints are the centres
        of what the camera sees of each, and their difference missed LIBERO's cabinet's slide
        axis by 14-80 degrees on goal's dev scenes (seeds 1020-1024, 47-74 for the middle and
        bottom drawers; the hand pulled the bar sideways and it slid out of the fingers) and by
        5-59 on spatial's; the centre-to-drawers sum by 1-29; the faces' line by under 0.5 on
        all twelve scenes measured (goal and spatial, shut and open drawers)."""
        owner = next((w for w in self._whole() if handle.label.startswith(f"{w.label} ")),
                     None)
        drawers = [] if owner is None else [
            k for k in self.kin(owner) if k is not owner and _words(k.label)[-1] == "drawer"]
        if not drawers:
            return _direction_of(body, handle, default)
        out = [sum(k.xyz[i] - owner.xyz[i] for k in drawers) for i in (0, 1)]
        line = _face_line([[p.xyz[:2] for p in (k, *self.parts(k))] for k in drawers])
        if line is not None:
            d = (-line[1], line[0])
            s = 1.0 if d[0] * out[0] + d[1] * out[1] >= 0 else -1.0
            return (s * d[0], s * d[1], 0.0)
        n = (out[0] ** 2 + out[1] ** 2) ** 0.5
        return (out[0] / n, out[1] / n, 0.0) if n > 1e-6 else _direction_of(body, handle, default)

    def find(self, *nouns: str) -> Keypoint | None:
        for noun in nouns:
            found = self.matches(noun)
            if len(found) == 1:
                return found[0]
        return None


def _face_line(groups: Sequence[Sequence[Sequence[float]]]) -> tuple[float, float] | None:
    """The horizontal direction (a unit xy vector) of the line that drawers' faces lie on,
    from each drawer's grounded points (its keypoint and surface points, xy metres): a shut
    drawer shows its face, whose points lie along one line (spread over FACE_SPREAD_M, their
    smaller principal spread under FACE_FLAT of the larger); an open one shows its inside
    too, and is left out. The pooled principal axis of the faces' points, each drawer's taken
    about its own mean; None where no drawer's face is seen as a line."""
    pooled = []
    for g in groups:
        if len(g) < 2:
            continue
        mx, my = (sum(p[i] for p in g) / len(g) for i in (0, 1))
        c = [(p[0] - mx, p[1] - my) for p in g]
        lo, hi, _ = _spread(c)
        if hi >= FACE_SPREAD_M ** 2 and lo <= FACE_FLAT * hi:
            pooled += c
    if not pooled:
        return None
    _, _, theta = _spread(pooled)
    return (math.cos(theta), math.sin(theta))


def _spread(c: Sequence[tuple[float, float]]) -> tuple[float, float, float]:
    """The smaller and larger principal second moments (m^2) of centred xy points and the
    angle (radians) of the larger's axis."""
    a = sum(x * x for x, _ in c) / len(c)
    b = sum(x * y for x, y in c) / len(c)
    d = sum(y * y for _, y in c) / len(c)
    r = math.hypot((a - d) / 2, b)
    return (a + d) / 2 - r, (a + d) / 2 + r, 0.5 * math.atan2(2 * b, a - d)


def _direction_of(body: Keypoint | None, handle: Keypoint, default: Sequence[float]
                  ) -> tuple[float, ...]:
    """Unit vector from a part's body keypoint to its handle (the pulling direction)."""
    if body is None or body.id == handle.id:
        return tuple(default)
    d = [h - b for h, b in zip(handle.xyz, body.xyz, strict=True)]
    d[2] = 0.0
    n = sum(v * v for v in d) ** 0.5
    return tuple(v / n for v in d) if n > 1e-6 else tuple(default)
