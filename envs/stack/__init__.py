"""RGB stacking in MJX: put the red object on the blue one; green is a distractor.

In the spirit of DeepMind's RGB-Stacking (Lee et al. 2021), rebuilt for MJX so
that thousands of copies step in parallel. Registered as `stack`; options
(`--env.NAME`) are the keyword arguments of `make`.

Robot: a gantry (slide x, y, z; hinge about z) carrying a two-finger parallel
gripper, instead of a full arm. Action, 5-D in [-1, 1]:
  0:3  TCP Cartesian velocity, at most 0.07 m/s per axis
  3    wrist rotation rate about z, at most 1 rad/s
  4    gripper: +1 closed, -1 fully open (85 mm), linear in between
Velocities are integrated into position-actuator targets, kept within 2 cm of
the TCP (no wind-up when blocked) and clipped to the 0.25 x 0.25 x 0.2 m
workspace above the table.

Observation: flat float32 [60], layout in envs.stack.layout (the same for every triplet option).

Reward (per step, in [0, 1]), the staged reward of RGB-Stacking: stage k
contributes (k + r_k) / 5 for the highest stage whose r_k > 0.01:
  0 reach and grasp red   r0 = (near(|red - TCP|, 1 cm, 25 cm) + both pads touch red) / 2
  1 lift red              r1 = grasped * min(height of red's bottom / 5 cm, 1)
  2 hover red above blue  r2 = grasped * red above blue's top * near(xy) * near(2 cm above)
  3 red stacked on blue   r3 = on blue (success without the gripper condition) * near(xy)
  4 stacked and retreated r4 = success * min((|TCP - red| - 2 cm) / 8 cm, 1)
`sparse=True` gives reward = success instead. metrics["success"]: red within
5 cm of blue in xy, at least 2 cm higher, touching blue, touching neither the
table nor the finger pads. Episodes never terminate; they are truncated after
`episode_steps` control steps.

Triplets (red / green / blue; sizes are full sizes):
  1  red 5 cm cube; green 5 cm cube; blue 8x8x4 cm slab. Easiest.
  2  red hexagonal prism (4.9 cm across flats, 4.5 cm tall); green triangular
     prism; blue wide octagonal prism (8.5 cm across, 3.5 cm tall).
  3  red trapezoid prism (6 cm base, 3.5 cm top, 4.5 cm tall, grasped across
     its 4.5 cm length); green pentagonal prism; blue 7x7x3 cm box.
  4  red sheared parallelogram prism (top offset 1.5 cm from its base); green
     4x7x3 cm flat box; blue pentagonal prism (7 cm across).
  5  red 3x3x8 cm pillar (tips over easily); green octagonal prism; blue
     trapezoid prism with a narrow 4.5x6 cm top.
Shapes are boxes where that is exact, otherwise convex meshes with 2n <= 16
vertices (n-gon prisms). At reset every object stands upright on its base face
at a random yaw, each in its own quadrant of the workspace (jittered as far as
its footprint allows); the gripper starts at a random position 12-20 cm high
with a random yaw, fingers open.

Triplet 0 draws one of the five triplets per episode, inside reset (so inside
the compiled program: a vmapped reset holds all five, and every auto-reset
draws again). One MJX model holds any triplet (envs.stack.mixture): every
object slot collides through one convex mesh whose vertices, frame and inertia
are looked up per env, with the same 12 contact pairs; boxes are 8-vertex
meshes there, so a triplet's physics under triplet 0 matches its own to
within the difference between MJX's box and mesh colliders (not bit for bit).
Episodes carry their triplet in `state.info["triplet"]` (1..5, for every
`triplet` option); the observation tells the triplets apart by its half
extents, as before. The env's `tasks` names them, so evaluation under triplet 0
also reports each triplet's success, return and episode count (`eval_success_triplet1` .. `5`, ...).

Curriculum over initial states (training-only, default 0, see
envs.eval_options): `pregrasp` is the probability that an episode starts with
the TCP at red's grasp point, the finger axis on red's grasp axis and each pad
7 mm from red's grasp face, so closing the fingers grasps red; `held` is the
probability that it starts with red 1-5 cm above the table, pinched between
the pads with the fingers commanded closed; `above` is the probability that it
starts with that grasp over blue's centre, red's bottom 0.5-2.5 cm above blue's
top, so that opening the fingers stacks red; `fallen` is the probability that
it starts with red on its side, a quarter turn about its grasp axis, which
stays horizontal (what an agent that knocks red over must recover from). The
starts are drawn per episode in reset with jax.random, at rest (held: within
0.1 mm of its equilibrium; fallen: exact for box-shaped reds, the prisms
settle onto a face), and work under any triplet. Their sum is at most 1.
`triplet_weights` (training-only, with triplet 0) draws the triplets in
proportion to five weights instead of uniformly, so that harder triplets can
be seen more often.

Physics: timestep 10 ms, 5 substeps per 50 ms control step (20 Hz),
semi-implicit Euler with `eulerdamp` disabled, Newton solver with 4
iterations and 6 line-search iterations, pyramidal friction cones. Why:
  * 10 ms is the largest step at which the default contact time constant of
    20 ms (MuJoCo clamps it to >= 2 timesteps) still holds a pinched object;
    longer steps make contacts soft enough that grasped objects creep out.
  * Explicit damping everywhere: with implicit damping (implicitfast, or
    Euler's default eulerdamp) the constraint solver computes contact forces
    for M while the integrator applies them through (M + h D)^-1, so damped
    fingers under-apply the squeeze: pads sank 2-7 mm into objects and the
    object rattled out of the grasp (oracle success fell to 50-75%). Explicit
    damping is stable while h c / m < 2 for every damped joint; the gantry
    (kp 1000 N/m, c 45 N s/m, 0.6 kg), wrist and fingers (kp 300 N/m, c 8 N s/m,
    0.1 kg with armature) all have h c / m <= 0.8 and h omega <= 0.55.
  * Finger targets are slew-limited to 5 mm per finger per control step
    (0.1 m/s): fast fingers tunnel through an object within a substep and fling
    it away.
  * The gantry is gravity-compensated: no sag, so a velocity command moves the
    TCP by exactly that amount.
  * Grasp creep: soft friction lets a pinched object slide at roughly
    (1 - d) g / (d b) (d the impedance, b = 2 / (d tau)); pad contacts use
    solimp d = 0.99-0.995 (default 0.9-0.95), which brings creep from
    ~2 mm/s down to below what an episode can notice.
  * Elliptic cones with impratio 10 diverged with so few solver iterations;
    pyramidal cones with 4 Newton iterations are stable and cheap.
  * Reset places objects exactly at rest, so no settling simulation is needed
    (auto-reset runs reset inside every vmapped step, as lax.cond becomes a
    select).
Contacts are 12 explicit pairs: pads x objects, objects x objects, objects x
table; everything else is visual. Pads touch mesh-shaped objects through an
invisible box inscribed between their parallel faces (see envs.stack.shapes).
Cameras `front_left` and `front_right` look at the workspace from the front
(-y side); geoms are planes, boxes, capsules and convex meshes only, and the
scene has materials, as the ray-cast camera needs.
"""
from __future__ import annotations

from envs import core

TRIPLET_CHOICES = (0, 1, 2, 3, 4, 5)
# Options that only shape training (curricula over initial states and over triplets); evaluation runs
# them at their defaults, which are the true task. See envs.eval_options.
TRAINING_ONLY = ("pregrasp", "held", "above", "fallen", "triplet_weights")
UNIFORM = (1.0, 1.0, 1.0, 1.0, 1.0)

OPTION_DOCS = {
    "triplet": "Which RGB-Stacking triplet of red / green / blue objects to stack (shapes in envs.stack); "
               "0 draws one of the five per episode.",
    "episode_steps": "Control steps (20 Hz) per episode; episodes end only by this truncation.",
    "sparse": "Reward 1 per step while stacked (the success metric) instead of the staged reward in [0, 1].",
    "pregrasp": "Training only: probability that an episode starts with the open gripper around red, ready to "
                "close on it (curriculum; evaluation uses 0).",
    "held": "Training only: probability that an episode starts with red lifted in the closed gripper "
            "(curriculum; evaluation uses 0).",
    "above": "Training only: probability that an episode starts with red in the closed gripper over blue, "
             "0.5-2.5 cm above it, so that opening the fingers stacks it (curriculum; evaluation uses 0).",
    "fallen": "Training only: probability that an episode starts with red on its side, its grasp axis horizontal "
              "(curriculum; evaluation uses 0); pregrasp + held + above + fallen <= 1.",
    "triplet_weights": "Training only, with triplet 0: the five triplets' relative draw frequencies, for example "
                       "1,1,1,2,2 to draw triplets 4 and 5 twice as often (evaluation draws uniformly).",
}


def _probability(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"env.{name}={value!r} is not valid; valid choices: a probability in [0, 1]")
    return float(value)


def make(triplet: int = 1, episode_steps: int = 400, sparse: bool = False, pregrasp: float = 0.0, held: float = 0.0,
         above: float = 0.0, fallen: float = 0.0, triplet_weights: tuple = UNIFORM):
    """The wrapped stacking env (20 Hz control, no action repeat)."""
    if triplet not in TRIPLET_CHOICES or isinstance(triplet, bool):
        raise ValueError(f"env.triplet={triplet!r} is not valid; valid choices: {', '.join(map(str, TRIPLET_CHOICES))} "
                         "(0: a random triplet per episode)")
    if isinstance(episode_steps, bool) or not isinstance(episode_steps, int) or episode_steps < 1:
        raise ValueError(f"env.episode_steps={episode_steps!r} is not valid; valid choices: an integer >= 1")
    if not isinstance(sparse, bool):
        raise ValueError(f"env.sparse={sparse!r} is not valid; valid choices: True, False")
    pregrasp, held, above = _probability("pregrasp", pregrasp), _probability("held", held), _probability("above", above)
    fallen = _probability("fallen", fallen)
    if pregrasp + held + above + fallen > 1.0:
        raise ValueError(f"env.pregrasp={pregrasp!r} plus env.held={held!r} plus env.above={above!r} plus "
                         f"env.fallen={fallen!r} is more than 1; valid choices: probabilities whose sum is at most 1")
    weights = tuple(triplet_weights) if isinstance(triplet_weights, (tuple, list)) else None
    if (weights is None or len(weights) != len(UNIFORM) or any(isinstance(w, bool) or not isinstance(w, (int, float))
                                                                or not 0.0 <= w < float("inf") for w in weights)
            or sum(weights) <= 0):
        raise ValueError(f"env.triplet_weights={triplet_weights!r} is not valid; valid choices: five non-negative "
                         "numbers, not all 0, for example 1,1,1,2,2")
    if triplet != 0 and len(set(weights)) > 1:
        raise ValueError(f"env.triplet_weights={triplet_weights!r} with env.triplet={triplet} is not valid; valid "
                         "choices: env.triplet=0 (a drawn triplet) or equal weights")
    from envs.stack.task import StackEnv

    env = StackEnv(triplet=triplet, sparse=sparse, pregrasp=pregrasp, held=held, above=above, fallen=fallen,
                   triplet_weights=weights if triplet == 0 else None)
    return core.wrap(env, episode_length=episode_steps, action_repeat=1)
