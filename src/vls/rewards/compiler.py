"""The offline reward compiler: instruction + keypoint table -> RewardProgram, no model needed.

It stands in for the VLM in the embedded default. It recognises a fixed set of task forms
(`UNDERSTOOD`), resolves the objects they name against the keypoint labels (by label words,
colour, or a relation: "left of", "right of", "nearest to", "leftmost", ...), and writes each
stage as reward source in the program format, which then goes through the same validator as
model-written code.

Directions are read in the suite's frame (`compile_instruction(front=, ahead=)`, from
`Suite.front` and `Suite.ahead`): "front", "in front of", "behind", "left" and "right" as the
scene's viewer (its main camera) sees it, "forward", "away", "back", "toward", "nearest" and
"farthest" from the robot's base. The default is Meta-World's, where the two agree: left = -x,
right = +x, forward / away = +y, backward / towards the robot = -y, up = +z. Distances are
metres. "flip" / "toggle" a switch or lever moves it up.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from vls.rewards.program import Keypoint, RewardProgram, compile_program
from vls.rewards.scene import (
    AHEAD,
    CLEAR_M,
    FRONT,
    GAP_M,
    SHUT_M,
    SIDE_M,
    TOP_M,
    CompileError,
    Scene,
    Target,
    directions,
    grasp_radius,
    unit,
)

__all__ = ["CLEAR_M", "GAP_M", "UNDERSTOOD", "CompileError", "compile_instruction",
           "directions"]

UNDERSTOOD = (
    "reach / touch / go to X",
    "push / slide X left | right | forward | backward;  push / slide X to | onto Y",
    "lift / pick up / raise X",
    "pick X and place it on | in | at Y;  put / place / stack / move X on | in | to Y",
    "open / close the (top | middle | bottom) drawer;  open the drawer and put X inside",
    "turn on | off the stove",
    "slide the window | door left | right;  open the window | door",
    "press / push / hit the button",
    "flip / toggle / turn on | off the switch | lever;  move the switch | lever up | down",
)

RIM_INNER = 0.6  # a wide object's rim: from 0.6 of its radius out
# ... and the fingers are free to close within RIM_OPEN_M (metres) beyond its radius, 3-D, of
# its centre keypoint (held open farther off): down at the rim. With 2 cm, a close 4 cm over
# the bowl's centre was free; the goal policy pinched the rim's lip there and the bowl slipped
# out in the lift, again and again (goal dev seed 1020). With 0.5 cm it closed 0.5 cm over the
# centre and held; on spatial dev seed 1020 (two tasks) the grasps held as well
RIM_OPEN_M = 0.005
# The offsets of the part programs, shared by every part and set from the hand's and the parts'
# sizes as the views show them, not from any task's scripted expert (the protocol): the hand
# hovers HOVER_M above what it goes for (the grasps' height), works a part from BEHIND_M beyond
# its keypoint on the far side (about a fist's half width), and passes over a hanging part (a
# lever whose hinge is above its tip; its arm is about 20 cm long in the views) HIGH_M above it
HOVER_M, BEHIND_M, HIGH_M = 0.05, 0.05, 0.25
# A carried object is let go with its centre within OVER_M (metres, horizontally) of the
# target's and within RELEASE_TOL_M of RELEASE_M above it, and is held shut until it is within
# OVER_M of that point (the drop is a centimetre or so). With a window from 1 to 7 cm over the
# plate's keypoint, the goal policy's own release (it opens over a target, as its
# demonstrations did) was rewarded from 5-6 cm up in the decoded path, which overestimated the
# descent: the bowl fell 5 cm, bounced from 1.9 to 3.8 cm off the plate's centre and missed
# LIBERO's 3 cm (goal dev seed 1020; at rest its centre lay 3.4 cm over the plate's keypoint)
OVER_M, RELEASE_M, RELEASE_TOL_M = 0.02, 0.04, 0.01
# ... and is first lifted until its centre is LIFT_M over the higher of the target's and its
# own starting height: a bowl (5 cm tall) then clears a plate and the surface it stood on by
# 1-2 cm. The hand 10 cm over the target (the rule before) stalled LIBERO's policy 2 cm short,
# where it carries of itself, for 13 of the episode's 27 chunks (dev seed 1020)
LIFT_M = 0.04
# The heights over a target (HOVER_M, RELEASE_M, the place's 3 cm) are those of an object's
# centre SET_M (metres) over its bottom: a bowl, 5 cm tall
SET_M = 0.025
# ... carried over it at most CEILING_M above it (about the height of the tallest thing a hand
# carries, a bottle: 16 cm in the views, with a few cm to spare)
CEILING_M = 0.20
# A stove's knob is turned by pushing its bar round with the closed fingers: the hand comes
# down beside the knob's keypoint, KNOB_M out from its axis (a knob in the views is 8-10 cm
# across, its bar reaching out to about half that), and sweeps round the axis by TURN_RAD
# radians a chunk. "On" is counterclockwise seen from above, the common convention for stove
# knobs (world knowledge, not read from the scene: a knob that turns the other way would be
# pushed against its stop); "off" is clockwise. The sweep runs KNOB_LIFT_M over the keypoint
# (the middle of the bar the views show), so the fingertips, which hang below the tool centre,
# clear the knob's hub: at the keypoint's height the hand stuck 6 cm out (dev seed 1020)
KNOB_M, TURN_RAD, KNOB_LIFT_M = 0.03, 1.0, 0.01
# A drawer opened by its handle for something to go in is pulled OPEN_M (metres) out: about a
# bowl's width (12-15 cm across in the views), so that one fits in. One opened for its own sake
# is pulled to its stop: towards OPEN_FULL_M out, farther than a drawer of the cabinets in the
# views travels (the cabinet is 13-19 cm deep in them). Pulled 12 cm, LIBERO's middle
# drawer stood 11.7 cm open, short of what its "open" predicate asks (goal dev seed 1020)
OPEN_M, OPEN_FULL_M = 0.12, 0.20
# ... by the middle of its bar, HANDLE_M (metres) behind the face the camera sees: half a bar's
# depth (1-2 cm in the views)
HANDLE_M = 0.01
_KP = "kp[{}]"  # a keypoint in reward source
DIAGONAL = 0.5 ** 0.5




@dataclass(frozen=True)
class _Stage:
    name: str
    body: str  # the `return ...` expression
    gripper: str | None = None






def _vec(v: Sequence[float]) -> str:
    return "torch.tensor([" + ", ".join(f"{x:.3f}" for x in v) + "])"






def _grasp(obj: str, radius: float = 0.0, axis: Sequence[float] | None = None,
           raise_by: float = 0.0, along: Sequence[float] | None = None,
           shut: float = SHUT_M) -> _Stage:
    """Down onto `obj` from above with the fingers open until they are around it, and shut
    there (the stage ends with the close). A narrow object is taken `raise_by` metres over
    its keypoint (`Scene.grasp_raise`: a tall one near its top). `radius`: a wide object's
    (`WIDE`) hand may end anywhere on its rim: horizontally between RIM_INNER * radius and
    radius from its centre (its middle holds nothing between the fingers); with the robot's
    closing `axis` (xy), only on the rim's two sides along it, where the fingers close across
    the wall. `along`: a narrow part (a drawer's handle) is come to along this direction
    (`approach_along`), not from above. `shut`: how far over or under that point a narrow
    object's hand shuts (`Scene.shut_height`; SHUT_M but for a flat object)."""
    if radius > 0:  # ... and shuts there: at a rim the policy's own close may not come
        inner = RIM_INNER * radius
        ring = f"radius={radius:.3f}, inner={inner:.3f}"
        if axis is not None:
            ring += f", axis=torch.tensor([{float(axis[0]):.3f}, {float(axis[1]):.3f}])"
        # open until near; `gripper_open_elsewhere` (open anywhere off the rim spots) was tried
        # and grasped less often: 0 of 5 dev episodes against 4 of 10 (seeds 1020-21, 2026-12-16)
        # keep=False: each action's close is judged where it starts. With the running max
        # (`keep`) a path that had crossed the loose ball or one rim spot was free to close
        # anywhere after it, and bowls were grasped less often (spatial and goal dev seeds)
        opened = (f"gripper_open_until_near(traj, grip, {obj}, radius={radius + RIM_OPEN_M:.3f}"
                  f", keep=False)")
        return _Stage("grasp", f"soft_and(approach_from_above(traj, {obj}, height=0.05, "
                               f"scale=0.02, {ring}), {opened}, "
                               f"gripper_shuts_there(traj, grip, {obj}, {ring}, keep=False))",
                      "close")
    # a narrow object is taken at its keypoint: open until within SHUT_M of it, shut within
    # it. Left to the policy, the close never came under a shifted layout (LIBERO goal, dev
    # seed 1020: the hand 1-2 cm from the wine bottle's centre for 5 chunks, fingers open). The
    # two gripper terms are one factor of the mean, so a path that is never at the object
    # scores as before (a third factor of 1 would dilute the approach's and advance the stage
    # from farther off)
    at = f"({obj} + {_vec((0, 0, raise_by))})" if raise_by > 0 else obj
    # a tall one (taken TOP_M under its top) is come to over its top: the grip site CLEAR_M
    # over it until within 2 cm of the grasp point horizontally (`approach_from_above`'s clear)
    high = f", clear={TOP_M + CLEAR_M:.3f}" if raise_by > 0 else ""
    come = (f"approach_from_above(traj, {at}, height=0.05, scale=0.02{high})" if along is None
            else f"approach_along(traj, {at}, {_vec(along)}, scale=0.02)")
    # a flat object: the fingers stay open, and are asked to shut, only that low
    near = f"radius={SHUT_M}" + (f", height={shut:g}" if shut < SHUT_M else "")
    return _Stage("grasp", f"soft_and({come}, gripper_open_until_near(traj, grip, {at}, "
                           f"{near}) * gripper_shuts_there(traj, grip, {at}, "
                           f"radius={SHUT_M}, height={shut:g}))", "close")




def _place_target(scene: Scene, o: Keypoint, phrase: str) -> Target:
    """Where `o`'s centre goes, as a point expression over kp: the keypoint the phrase names,
    or, for "the front | back | left | right (side) of Y" ("in front of Y", "behind Y"), a
    point on the table beside Y on that side (`directions`: the viewer's), with a gap of
    GAP_M between Y's farthest surface point that way and o's edge, at o's own height now
    (o is set down on the surface it stands on)."""
    phrase = phrase.strip().lower()
    m = (re.match(r"(?:the\s+)?(?P<side>front|back|left|right)(?:\s+side)?\s+of\s+(?P<ref>.+)",
                  phrase)
         or re.match(r"(?P<side>front of|behind)\s+(?P<ref>.+)", phrase))
    if not m:
        ref = scene.resolve(phrase)
        return Target(_KP.format(ref.id), ref, ref.xyz)
    side = {"front of": "front", "back": "behind"}.get(m["side"], m["side"])
    ref = scene.resolve(m["ref"])
    d = scene.dirs[side]
    reach = scene.reach_along(ref, d)
    off = (SIDE_M if reach is None else max(reach, 0.0)) + GAP_M + scene.half_width(o)
    shift = (d[0] * off, d[1] * off, o.xyz[2] - ref.xyz[2])
    return Target(f"({_KP.format(ref.id)} + {_vec(shift)})", ref,
                   tuple(a + b for a, b in zip(ref.xyz, shift, strict=True)))


def _pick_place(scene: Scene, o: Keypoint, goal: Target, axis: Sequence[float] | None
                ) -> list[_Stage]:
    """Grasp `o`, lift it, carry it over `goal` (where its centre goes, `_place_target`) and set
    it down there; lift and carry keep its bottom CLEAR_M over what stands in the way."""
    obj, target = _KP.format(o.id), goal.expr
    # the held object's path: the hand's, shifted by where the object is now against the
    # hand (its keypoint is tracked and moves with it). Carry and place steer the object's
    # centre over the target's, not the hand: LIBERO's "on" wants the two within 3 cm,
    # and a bowl held by its rim hangs 4-5 cm beside the hand (dev seed 1021: released over
    # the plate by the hand, it came to rest 4 cm off its centre)
    held = f"(traj + ({obj} - traj[:, :1]))"
    # heights over the target are the centre's: a taller object than SET_M's is set down
    # with its centre higher by the difference of half heights (a bottle's is 8 cm: its
    # centre 4 cm over the target could never come, and the release never did: goal dev
    # seeds 1020-1021)
    up = max(0.0, scene.half_height(o) - SET_M)
    release = f"{target} + {_vec((0, 0, RELEASE_M + up))}"
    lift = f"max({target}[2], {o.xyz[2]:.3f}) + {LIFT_M + up:.3f}"
    floor, ceiling = f"{target}[2] + {HOVER_M + up:.3f}", CEILING_M + up
    # the centre's height at which the bottom clears the obstacles (None: nothing in the way);
    # the carry then stays that high until the place comes down over the target
    clear = scene.clearance(o, goal)
    if clear is not None and clear > max(goal.xyz[2], o.xyz[2]) + LIFT_M + up:
        lift, floor = f"max({lift}, {clear:.3f})", f"max({floor}, {clear:.3f})"
        ceiling = max(ceiling, clear - goal.xyz[2] + HOVER_M)
    return [_grasp(obj, grasp_radius(o.label), axis, scene.grasp_raise(o),
                   shut=scene.shut_height(o)),
            # up first, clear of what stands between (the hand dragged the bowl along the
            # table to the plate and lost it on the way: LIBERO dev seed 1021), and clear
            # of where the object starts (its grounded height now, a literal: the tracked
            # keypoint rises with it). Over the target alone, a bowl in a raised drawer
            # counted as lifted where it lay and was dragged into the drawer's wall
            # (LIBERO dev seed 1020)
            _Stage("lift", f"soft_and(rise_to({held}, {lift}), gripper_held_closed(grip))"),
            # over the target anywhere between HOVER_M and CEILING_M above it: a reach for
            # one point over it held the stage below its threshold while the policy
            # carried the bowl 5-7 cm over the plate and let it go there (LIBERO dev seed
            # 1021); with no ceiling, it carried a bottle 29 cm over the cabinet and spent
            # the episode's last 9 chunks coming down (goal dev seed 1021)
            _Stage("carry", f"soft_and(over({held}, {target}, radius={OVER_M}, "
                            f"height={HOVER_M + up:.3f}, ceiling={ceiling:.3f}), "
                            f"above_plane({held}[:, 1:], {floor}), gripper_held_closed(grip))"),
            # down over it, and the gripper opens there and nowhere on the way (the stage
            # ends with the release)
            _Stage("place", f"soft_and(reach({held}, {target} + {_vec((0, 0, 0.03 + up))}, "
                            f"scale=0.03), gripper_opens_there({held}, grip, {release}, "
                            f"radius={OVER_M}, height={RELEASE_TOL_M}), "
                            f"gripper_closed_until_near({held}, grip, {release}, "
                            f"radius={OVER_M}))", "open")]


def _plan(text: str, scene: Scene, axis: Sequence[float] | None = None,
          grasp_handles: bool = False, then: bool = False, hook_front: bool = False
          ) -> list[_Stage]:
    """The stages for `text`; `then`: another task follows it (a drawer opened for something
    to go in is opened that far, not to its stop)."""
    t = " ".join(text.lower().replace(",", " ").split())
    # two tasks in one: "open the top drawer and put the bowl inside" (inside: the drawer just
    # opened); each half is planned on its own and the stages run in order
    m = re.match(r"(?P<first>(?:open|pull out|pull open)\s.*?\bdrawer\b.*?)\s+and\s+(?:then\s+)?"
                 r"(?P<second>(?:put|place|drop|set)\s.+)$", t)
    if m:
        second = m["second"]
        level = re.search(r"\b(top|middle|bottom)\b", m["first"])
        drawer = f"the {level.group(1)} drawer" if level else "the drawer"
        second = re.sub(r"\s+(?:inside|in it|into it)$", f" in {drawer}", second)
        return (_plan(m["first"], scene, axis, grasp_handles, then=True, hook_front=hook_front)
                + _plan(second, scene, axis, grasp_handles, hook_front=hook_front))
    level = re.search(r"\b(top|middle|bottom)\b", t)
    if re.search(r"\bdrawer\b", t) and not re.search(r"\b(?:put|place|drop|stack)\b", t):
        which = f"{level.group(1)} " if level else ""  # a cabinet's level: "the top layer"
        if re.search(r"\b(?:close|shut|in)\b", t):
            t = f"close the {which}drawer"
        elif re.search(r"\b(?:open|out|pull)\b", t):
            t = f"open the {which}drawer"
    kp = _KP

    m = re.match(r"(?:turn|switch)\s+(?P<on>on|off)\s+(?:the\s+)?(?:stove|burner|cooktop)$", t) \
        or re.match(r"(?:turn|switch)\s+(?:the\s+)?(?:stove|burner|cooktop)\s+(?P<on>on|off)$", t)
    if m:  # beside the knob from above, the fingers closed, then round its axis
        knob = scene.find("knob")
        if knob is None:
            raise CompileError(f"no stove knob in the scene; keypoints: {scene.labels()}")
        at, turn = kp.format(knob.id), TURN_RAD if m["on"] == "on" else -TURN_RAD
        ring = f"radius={KNOB_M + 0.01:.3f}, inner={KNOB_M - 0.01:.3f}"
        # beside it means down at its bar's height too: outside the ring approach_from_above
        # accepts a hand hovering HOVER_M over the knob, and the stage (with no gripper event to
        # end it) passed with the hand 4 cm above (LIBERO dev seed 1020). Asked only within the
        # ring: asked everywhere, it brought the hand down beside the knob's dial (8-10 cm
        # across in the views) and held it against the dial's edge, 6.6 cm out, for 10-20
        # chunks (dev seeds 1020-1021), where it must come over the dial to the bar on top
        inside = (f"torch.sigmoid(({KNOB_M + 0.01:.3f} - torch.linalg.vector_norm("
                  f"traj[:, -1, :2] - {at}[:2], dim=-1)) / 0.005)")
        low = (f"closeness(torch.relu(traj[:, -1, 2] - {at}[2] - {2 * KNOB_LIFT_M:.3f}) * "
               f"{inside}, 0.01)")
        return [_Stage("beside the knob", f"soft_and(approach_from_above(traj, {at}, "
                                          f"height={HOVER_M}, scale=0.01, {ring}), {low}, "
                                          "gripper_held_closed(grip))"),
                _Stage(f"turn {m['on']}", f"soft_and(sweep_about(traj, {at}, radius={KNOB_M}, "
                                          f"angle={turn}, height={KNOB_LIFT_M}), "
                                          "gripper_held_closed(grip))")]

    m = re.match(r"(?:move|bring|take) the (?:gripper|hand|arm|end effector) to\s+(?P<obj>.+)", t)
    if m:
        o = scene.resolve(m["obj"])
        return [_Stage("reach", f"reach(traj, {kp.format(o.id)}, scale=0.05)")]

    m = (re.match(r"(?:pick up|pick|grab|take|grasp|lift)\s+(?P<obj>.+?)\s+(?:and\s+)?(?:then\s+)?"
                  r"(?:put|place|drop|set|move|stack)\s+(?:it\s+)?(?:on top of|onto|on|into|inside"
                  r"|in|at|to)\s+(?P<tgt>.+)", t)
         or re.match(r"(?:put|place|move|drop|set|stack)\s+(?P<obj>.+?)\s+(?:on top of|onto|on|"
                     r"into|inside|in|at|to)\s+(?P<tgt>(?!the (?:left|right)\b).+)", t))
    if m:
        o = scene.resolve(m["obj"])
        return _pick_place(scene, o, _place_target(scene, o, m["tgt"]), axis)

    m = re.match(r"(?:push|slide|shove|move)\s+(?P<obj>.+?)\s+(?:to the\s+|towards? the\s+)?"
                 r"(?P<dir>left|right|forward|backward|back|away|toward|towards)(?:\s.*)?$", t)
    if m and not re.search(r"\b(drawer|window|door|lever|switch)\b", m["obj"]):
        o = scene.resolve(m["obj"])
        d = scene.dirs["toward" if m["dir"] == "towards" else m["dir"]]
        behind = f"{kp.format(o.id)} - 0.06 * {_vec(d)}"
        return [_Stage("get behind", f"reach(traj, {behind}, scale=0.04)"),
                _Stage("push", f"reach(traj, {kp.format(o.id)} + 0.10 * {_vec(d)}, scale=0.04)")]

    m = re.match(r"(?:push|slide|shove)\s+(?P<obj>.+?)\s+(?:on)?to(?:wards?)?\s+"
                 r"(?P<tgt>.+)", t)
    if m and not re.search(r"\b(left|right|forward|backward|back|away)$", t):
        o = scene.resolve(m["obj"])
        target = _place_target(scene, o, m["tgt"])
        if grasp_radius(o.label) > 0:  # a plate has nothing at its centre to take hold of,
            # and the hand's push meets only its low rim: it is taken by the rim, carried
            # there and set down (LIBERO goal, dev seed 1020: taken at its centre, 0 / 1)
            return _pick_place(scene, o, target, axis)
        # take hold of the object and bring it to the target, as pushing policies trained on
        # Meta-World's push expert do (a "get behind, then push" program pulled the hand away
        # from the policy's own grasp: 0 / 10 under `position`)
        return [_grasp(kp.format(o.id), raise_by=scene.grasp_raise(o),
                       shut=scene.shut_height(o)),
                _Stage("push", f"soft_and(reach(traj, {target.expr}, scale=0.04), "
                               "gripper_held_closed(grip))")]

    # the whole sentence must parse: a direction word it does not know is refused, not read as
    # the default (up)
    m = re.match(r"(?:flip|toggle|turn|switch|raise|lower|lift|push|pull|move|press)\s+"
                 r"(?:on\s+|off\s+|up\s+|down\s+)?(?:the\s+)?(?:light\s+)?(?P<part>switch|lever)"
                 r"(?:\s+(?:up|down|on|off))?$", t)
    if m:
        part = scene.find(m["part"], "switch", "lever")
        if part is None:
            raise CompileError(f"no {m['part']} in the scene; keypoints: {scene.labels()}")
        down = bool(re.search(r"\b(?:down|lower|off)\b", t))
        tip = kp.format(part.id)
        if down:  # press the tip down from just above it, down and towards the hinge (behind
            # it) at 45 degrees; the tip keypoint moves with the lever: the target moves on
            # every chunk
            return [_Stage(f"over the {m['part']}",
                           f"reach(traj, {tip} + {_vec((0, 0, HOVER_M))}, scale=0.04)"),
                    _Stage("move down", f"reach(traj, {tip} + "
                                        f"{_vec((0, BEHIND_M * DIAGONAL, -BEHIND_M * DIAGONAL))})")]
        # up: a hanging lever (hinge above and behind its tip) is swung up from its far side,
        # reached from high over it, then pushed up and towards the robot at 45 degrees
        return [_Stage(f"over the {m['part']}",
                       f"reach(traj, {tip} + {_vec((0, BEHIND_M, HIGH_M))}, scale=0.05)"),
                _Stage(f"behind the {m['part']}",
                       f"reach(traj, {tip} + {_vec((0, BEHIND_M, 0.0))}, scale=0.03)"),
                _Stage("move up", f"move_along(traj, {_vec((0, -DIAGONAL, DIAGONAL))}, 0.08)")]

    m = re.match(r"(?:lift|raise|pick up|pick|grab|take|hold up)\s+(?P<obj>.+?)(?:\s+up)?"
                 r"(?:\s+(?:off|from) the table)?$", t)
    if m:
        o = scene.resolve(m["obj"])
        return [_grasp(kp.format(o.id), raise_by=scene.grasp_raise(o),
                       shut=scene.shut_height(o)),
                _Stage("lift", f"soft_and(reach(traj, {kp.format(o.id)} + {_vec((0, 0, 0.10))}), "
                               "gripper_held_closed(grip))")]

    m = re.match(r"(?P<verb>open|pull out|pull open|close|shut|push in|push shut)\s+(?:the\s+)?"
                 r"(?:.*\s)?drawer", t)
    if m:
        which = f"{level.group(1)} " if level else ""
        handle = scene.find(f"{which}drawer handle", f"{which}drawer")
        if handle is None:
            many = scene.matches("drawer handle")
            raise CompileError(f"which drawer? {', '.join(repr(k.label) for k in many)}" if len(
                many) > 1 else f"no drawer in the scene; keypoints: {scene.labels()}")
        body = scene.find(f"{which}drawer body", f"{which}drawer")
        pull = scene.pull_direction(body, handle, scene.dirs["toward"])
        sign = 1.0 if m["verb"] in ("open", "pull out", "pull open") else -1.0
        if sign > 0 and grasp_handles:
            # The fingers close round the handle's bar and pull it to where the open drawer's
            # handle will be (a literal: the tracked handle moves with the drawer); the close
            # is something that happened, where a "reach handle" stage advanced on its planned
            # chunk with the hand 10 cm off (LIBERO goal, dev seed 1020). The bar is taken from
            # its front, along the pull (from above, the hand met the ledge of the drawer over
            # it and stood 9-15 cm out for 14 chunks), round its middle HANDLE_M behind the
            # face the camera sees (closed at the keypoint, the pads caught the bar's front
            # edge and slid off it as the hand pulled, three times; dev seed 1020)
            at = f"({kp.format(handle.id)} - {_vec([HANDLE_M * v for v in pull])})"
            travel = OPEN_M if then else OPEN_FULL_M
            end = [h + (travel - HANDLE_M) * v for h, v in zip(handle.xyz, pull, strict=True)]
            return [_grasp(at, along=pull),
                    _Stage("open", f"soft_and(reach(traj, {_vec(end)}, scale=0.04), "
                                   "gripper_held_closed(grip))")]
        reach = f"reach(traj, {kp.format(handle.id)}, scale=0.04)"
        if hook_front:
            # hooked at its front bar, its farthest grounded point along the pull, arriving
            # along the pull: the centre of what the cameras see of Meta-World's handle (a bar
            # on two posts) lies 3.4 cm behind the bar, and reached for there the straight way
            # the hand met the drawer's side or the bar's end and stood (0 / 4 dev seeds; the
            # oracle's keypoint, where the expert hooks it, is the bar)
            front = scene.reach_along(handle, pull) or 0.0
            at = f"({kp.format(handle.id)} + {_vec([front * v for v in pull])})"
            reach = f"approach_along(traj, {at}, {_vec(pull)}, scale=0.04)"
        return [_Stage("reach handle", reach),
                _Stage("open" if sign > 0 else "close",
                       f"move_along(traj, {_vec(tuple(sign * v for v in pull))}, 0.15)")]

    m = re.match(r"(?:open|swing|pull|push)\s+(?:the\s+)?(?P<part>window|door)(?:\s+open)?$", t) \
        or re.match(r"(?:slide|swing|pull)\s+(?:the\s+)?(?P<part>window|door)\s+open$", t)
    if m:  # no direction given: a sliding window opens to the right, a hinged door swings
        # towards -x (Meta-World's layout; a VLM would read it from the image)
        part = m["part"]
        handle = scene.find(f"{part} handle", part)
        if handle is None:
            raise CompileError(f"no {part} in the scene; keypoints: {scene.labels()}")
        d = scene.dirs["right" if part == "window" else "left"]
        start = f"{kp.format(handle.id)} - 0.05 * {_vec(d)}"
        if part == "door":
            # a hinged door's handle swings on an arc as it opens: the pull aims just beyond
            # the tracked handle, renewed every chunk (as a sliding window's), so the hand
            # stays on it. A straight 10 cm a chunk along -x rose off the handle with the door
            # 13 degrees open, and the hand went on alone to the workspace's edge (Meta-World
            # dev seed 1000; vls 0 / 10 on the test seeds, against the rewards alone's 7 / 10)
            pull = f"reach(traj, {kp.format(handle.id)} + 0.06 * {_vec(d)}, scale=0.04)"
        else:
            pull = f"move_along(traj, {_vec(d)}, 0.10)"
        return [_Stage("reach handle", f"reach(traj, {start}, scale=0.04)"),
                _Stage(f"open {part}", pull)]

    m = re.match(r"(?:slide|move|push|pull|open|close)\s+(?:the\s+)?"
                 r"(?P<part>window|sliding door|door)\s+(?:to the\s+)?(?P<dir>left|right)", t)
    if m:
        part = "window" if m["part"] == "window" else "door"
        handle = scene.find(f"{part} handle", part, "window handle", "door handle")
        if handle is None:
            raise CompileError(f"no {part} in the scene; keypoints: {scene.labels()}")
        d = scene.dirs[m["dir"]]  # the hand pushes from the handle's far side
        return [_Stage("reach handle", f"reach(traj, {kp.format(handle.id)} - 0.05 * {_vec(d)}, "
                                       "scale=0.04)"),
                # the handle keypoint moves with the window: a target just beyond it, renewed
                # every chunk, keeps the hand on the handle's line
                _Stage(f"slide {m['dir']}", f"reach(traj, {kp.format(handle.id)} + 0.06 * "
                                            f"{_vec(d)}, scale=0.04)")]

    if re.match(r"(?:press|push|hit|click|tap)\s+(?:the\s+|on the\s+)?(?:.*\s)?button", t):
        button = scene.find("button")
        if button is None:
            raise CompileError(f"no button in the scene; keypoints: {scene.labels()}")
        d = scene.dirs["down"] if re.search(r"\b(down|from above|top)\b", t) else scene.dirs[
            "forward"]
        front = f"{kp.format(button.id)} - 0.04 * {_vec(d)}"
        return [_Stage("reach button", f"reach(traj, {front}, scale=0.04)"),
                _Stage("press", f"soft_and(move_along(traj, {_vec(d)}, 0.04, scale=0.02), "
                                f"touch(traj, {kp.format(button.id)}))")]

    m = re.match(r"(?:reach for|reach|touch|go to|move to|move the (?:gripper|hand|arm) to|point at"
                 r"|approach|hover over)\s+(?P<obj>.+)", t)
    if m:
        o = scene.resolve(m["obj"])
        return [_Stage("reach", f"reach(traj, {kp.format(o.id)}, scale=0.05)")]

    raise CompileError(f"cannot compile {text!r}. Understood forms: " + "; ".join(UNDERSTOOD))


def compile_instruction(instruction: str, keypoints: Sequence[Keypoint], horizon: int = 16,
                        advance: float = 0.8, reinforce: float = 0.6,
                        closing_axis: Sequence[float] | None = None,
                        front: Sequence[float] | None = None,
                        ahead: Sequence[float] | None = None,
                        grasp_handles: bool = False, hook_front: bool = False,
                        pad_below: float | None = None) -> RewardProgram:
    """A validated RewardProgram for the instruction over these keypoints. `closing_axis`:
    the robot's fingers' closing direction in the world's xy plane (its own kinematics, as
    `Suite.closing_axis` gives it), for grasps by a rim; None: a rim anywhere round.
    `front`, `ahead`: the scene's frame (`directions`; `Suite.front`, `Suite.ahead`), two
    numbers each in the world's xy plane; None: Meta-World's. `grasp_handles`: the robot
    opens a drawer by closing its fingers round the handle and pulling (`Suite.grasp_handles`);
    False: it hooks the handle with the fingers open, as Meta-World's arm does, at its
    grounded centre, or, with `hook_front` (`Suite.hook_front`), at its front bar, arriving
    along the pull. `pad_below`: how far the robot's finger pads reach under its tool centre
    (`Suite.pad_below`), for a flat object's grasp (`Scene.shut_height`); None: not modelled."""
    if not isinstance(instruction, str) or not instruction.strip():
        raise CompileError("the instruction is empty")
    if not keypoints:
        raise CompileError("the keypoint table is empty")
    if closing_axis is not None:
        unit(closing_axis, "closing_axis")  # raises a CompileError that names it
    scene = Scene(keypoints, FRONT if front is None else front,
                   AHEAD if ahead is None else ahead, pad_below)
    stages = _plan(instruction, scene, closing_axis, grasp_handles, hook_front=hook_front)
    data = {"task": instruction.strip(),
            "keypoints": [{"id": k.id, "label": k.label, "xyz": list(k.xyz)} for k in keypoints],
            "stages": [{"name": s.name, "advance": advance, "reinforce": reinforce,
                        "gripper": s.gripper,
                        "source": f"def reward(traj, kp{', grip' if 'grip' in s.body else ''}):"
                                  f"\n    return {s.body}\n"}
                       for s in stages]}
    return compile_program(data, horizon=horizon)
