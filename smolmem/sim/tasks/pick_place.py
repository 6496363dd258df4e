"""PickPlace: pick a named cube (a distractor of another colour is present) and put it in a bowl or on a target."""

from __future__ import annotations

import mujoco
import numpy as np

from smolmem.sim.tasks.base import (
    COLORS,
    CUBE_HALF,
    NOT_DONE,
    EpisodeState,
    Task,
    add_bowl,
    add_cube,
    add_pad,
    body_geoms,
    body_state,
    sample_separated,
    set_free_pose,
)

_BOWL_TEMPLATES = ("put the {c} cube in the {t} bowl", "place the {c} block into the {t} bowl",
                   "pick up the {c} cube and drop it in the {t} bowl")
_PAD_TEMPLATES = ("put the {c} cube on the {t} target", "place the {c} block on the {t} mark",
                  "move the {c} cube onto the {t} target")


# the named cube's centre this far above where it rests on the table: it was lifted, not pushed or tipped (a cube
# tipped onto an edge rises ~0.5 cm)
LIFTED = 0.015
# Below this (LeRobot's gripper 0-100), jaws that had closed on the 2.5 cm cube (~18) hold nothing: it slipped out
JAWS_SHUT = 10.0
# How a PickPlace episode ended (`PickPlace.outcome`): a failed one by what happened to the named cube last
PLACED = "placed"
NOT_PICKED = "not picked up"
WRONG_CUBE = "picked the other cube"
SLIPPED = "slipped from the jaws"
RELEASED_EARLY = "let go on the way"
BESIDE_GOAL = "put down beside the goal"
HELD = "still held at the end"
KNOCKED_OFF = "knocked off the table"
OUTCOMES = (PLACED, NOT_PICKED, WRONG_CUBE, SLIPPED, RELEASED_EARLY, BESIDE_GOAL, HELD, NOT_DONE, KNOCKED_OFF)


class PickPlace(Task):
    name = "PickPlace"
    max_steps = 220
    failure = KNOCKED_OFF
    # "other": the same scene, the instruction names the distractor's colour, and success is placing that cube;
    # "blank": no instruction at all (success: the usual cube, which nothing names)
    language_probes = ("other", "blank")

    def __init__(self, distractor: bool = True):
        self.distractor = distractor

    def build(self, spec: mujoco.MjSpec) -> None:
        add_cube(spec, "cube")
        add_cube(spec, "distractor")
        add_bowl(spec, "bowl")
        add_pad(spec, "pad", radius=0.035)

    def bind(self, model: mujoco.MjModel) -> None:
        self.bowl_mocap = model.body("bowl").mocapid[0]
        self.pad_mocap = model.body("pad").mocapid[0]
        self.cube_geom = model.geom("cube_geom").id
        self.distractor_geom = model.geom("distractor_geom").id
        self.bowl_geoms = body_geoms(model, "bowl")
        self.pad_geom = model.geom("pad_geom").id
        self.cube_body = model.body("cube").id
        self.distractor_body = model.body("distractor").id
        self.named_body, self.other_body = self.cube_body, self.distractor_body

    def reset(self, model, data, rng, cue_rng, options) -> EpisodeState:
        names = list(COLORS)
        cube_c, distractor_c, target_c = (names[i] for i in rng.choice(len(names), size=3, replace=False))
        use_bowl = bool(rng.integers(2))
        cube_xy, target_xy, distractor_xy = sample_separated(rng, 3, min_dist=0.1)
        cube_yaw, distractor_yaw = rng.uniform(-np.pi / 4, np.pi / 4, size=2)
        set_free_pose(model, data, "cube_joint", [*cube_xy, CUBE_HALF], cube_yaw)
        far = [0.0, 0.6, -0.5]  # parked under the table when unused
        set_free_pose(model, data, "distractor_joint", [*distractor_xy, CUBE_HALF] if self.distractor else far,
                      distractor_yaw)
        model.geom_rgba[self.cube_geom, :3] = COLORS[cube_c]
        model.geom_rgba[self.distractor_geom, :3] = COLORS[distractor_c]
        data.mocap_pos[self.bowl_mocap] = [*target_xy, 0.0] if use_bowl else [0.0, -0.6, -0.5]
        data.mocap_pos[self.pad_mocap] = [*target_xy, 0.0] if not use_bowl else [0.0, -0.6, -0.5]
        for g in self.bowl_geoms:
            model.geom_rgba[g, :3] = COLORS[target_c]
        model.geom_rgba[self.pad_geom, :3] = COLORS[target_c]
        templates = _BOWL_TEMPLATES if use_bowl else _PAD_TEMPLATES
        probe = options.get("language_probe")
        named = distractor_c if probe == "other" and self.distractor else cube_c
        instruction = templates[int(rng.integers(len(templates)))].format(c=named, t=target_c)
        if probe == "blank":
            instruction = ""
        self.named_body = self.distractor_body if named != cube_c else self.cube_body
        self.other_body = self.cube_body if named != cube_c else self.distractor_body
        self.target_xy = np.asarray(target_xy)
        self.use_bowl = use_bowl
        self.lifted = False
        self.other_lifted = False
        self.carried = False  # the named cube is off the table now
        self.fall: str | None = None  # how it last came back down: SLIPPED, RELEASED_EARLY or BESIDE_GOAL
        return EpisodeState(instruction=instruction, extras={
            "cube_xy": np.asarray(cube_xy), "cube_yaw": float(cube_yaw), "target_xy": self.target_xy,
            "use_bowl": use_bowl,
        })

    def environment_state(self, model, data) -> np.ndarray:
        """The named cube (not the distractor, unless a language probe named it) and the bowl's or target's centre."""
        return np.array([*body_state(data, self.named_body), *self.target_xy], dtype=np.float32)

    @property
    def goal_radius(self) -> float:
        """How far from the goal's centre the cube may rest (metres)."""
        return 0.035 if self.use_bowl else 0.03

    def evaluate(self, model, data, tcp) -> tuple[bool, bool]:
        """Success: the named cube was lifted off the table, then put down on the goal and let go (pushed onto the
        pad, which has no collision, it is not placed)."""
        body = self.named_body
        cube = data.xpos[body]
        self.lifted = self.lifted or cube[2] > CUBE_HALF + LIFTED
        in_target = np.linalg.norm(cube[:2] - self.target_xy) < self.goal_radius
        resting = cube[2] < 0.03 and np.linalg.norm(data.cvel[body][3:]) < 0.05
        released = tcp[2] - cube[2] > 0.02  # the gripper has let go and moved up
        fell = cube[2] < -0.05
        return bool(self.lifted and in_target and resting and released), bool(fell)

    def track(self, data, gripper: float) -> None:
        """Each time the lifted named cube comes back down off the goal, note how: out of jaws that then shut
        (slipped), let go far from the goal, or set down beside it (within twice the goal's radius)."""
        named = data.xpos[self.named_body]
        self.other_lifted = self.other_lifted or data.xpos[self.other_body][2] > CUBE_HALF + LIFTED
        if named[2] > CUBE_HALF + LIFTED:
            self.carried = True
            return
        if not self.carried or named[2] > CUBE_HALF + 0.005:
            return
        self.carried = False
        off = float(np.linalg.norm(named[:2] - self.target_xy))
        if off < self.goal_radius:
            self.fall = None
        elif gripper < JAWS_SHUT:
            self.fall = SLIPPED
        else:
            self.fall = BESIDE_GOAL if off < 2 * self.goal_radius else RELEASED_EARLY

    def outcome(self, success: bool, failed: bool) -> str:
        if success:
            return PLACED
        if failed:
            return self.failure
        if not self.lifted:
            return WRONG_CUBE if self.other_lifted else NOT_PICKED
        if self.carried:
            return HELD
        return self.fall or NOT_DONE
