"""Where a batched MJX action step spends its time, and what each cost lever buys
without breaking the stand-up: one script for one device call.

1. Breakdown: one physics step of B robots mid stand-up (after 6 scripted actions),
   split into MJX's stages, each jitted and vmapped alone and timed (median of
   repeats, synchronised): smooth (kinematics, COM, inertia, factor M), collision,
   constraint assembly, velocity + actuation + acceleration, the constraint solver,
   integration; and the whole `mjx.step` for comparison.
2. Levers: per model variant (float32 or float64; solver and line-search
   iterations; the 18 explicit self-collision pairs on or off; joint friction loss
   on or off), B perturbed robots (±2° joint noise, friction ±20 %, the same
   initial states for every variant) play the scripted stand-up in one batch:
   computed physics steps/s (every robot steps until the slowest has settled),
   the goal rate, and the robots whose outcome differs from the base variant's.
   Variants run in the order given until `--budget` seconds have passed; every
   result is appended to `--out` as one JSON line when it is done. `NAME@N`
   plays a variant on N robots instead of `--batch` (a batch-size scan: its
   robots are other draws, so it is compared with the base by goal rate only).

    python -m benchmarks.gpu_levers --batch 8192 --out levers.jsonl \
        --variants f32,f32-solver1,f32-nopairs,f32-both,f64
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import tempfile
import time

import numpy as np


@dataclasses.dataclass(frozen=True)
class Variant:
    dtype: str = "float32"
    iterations: int | None = None  # solver iterations (model: 4)
    ls_iterations: int | None = None  # line search (model: 8)
    pairs: bool = True  # the 18 explicit self-collision pairs
    frictionloss: bool = True  # joint friction loss (one constraint row a joint)
    max_contact_points: int | None = None  # MJX: keep the deepest N contacts
    max_geom_pairs: int | None = None  # MJX: broad phase keeps the N nearest pairs
    # Physics time step in seconds (model: 0.002); it must divide the 50 ms
    # control period, whose substeps are round(0.05 / timestep).
    timestep: float | None = None
    solver: str | None = None  # "CG" or "NEWTON" (model: Newton)
    cone: str | None = None  # "ELLIPTIC" or "PYRAMIDAL" (model: pyramidal)
    pair_condim: int | None = None  # the self-collision pairs' condim (model: 3)
    sensor: bool = True  # the torso quaternion sensor (the task reads xmat)


V = Variant
VARIANTS = {
    "f64": V(dtype="float64"),
    "f32": V(),
    "f32-solver1": V(iterations=1, ls_iterations=4),
    "f32-solver2": V(iterations=2, ls_iterations=4),
    "f32-maxcon16": V(max_contact_points=16),
    "f32-maxcon8": V(max_contact_points=8),
    "f32-maxpairs8": V(max_geom_pairs=8),
    "f32-solver1-maxcon16": V(iterations=1, ls_iterations=4, max_contact_points=16),
    "f32-nopairs": V(pairs=False),
    "f32-both": V(iterations=1, ls_iterations=4, pairs=False),
    "f32-nofrictionloss": V(frictionloss=False),
    "f32-dt1": V(timestep=0.001),
    "f32-dt2.5": V(timestep=0.0025),
    "f32-dt5": V(timestep=0.005),
    "f32-dt10": V(timestep=0.01),
    # The paper runs' 5 ms step with the solver lever that keeps the stand-up on
    # MuJoCo C (BENCHMARKS.md): the cheapest MJX physics still to be validated.
    "f32-dt5-solver2": V(iterations=2, ls_iterations=4, timestep=0.005),
    # MJX keeps a contact slot for every possible contact (71 a robot, 4 pyramid
    # rows each); at most 14 touch at once on MuJoCo C in random-action episodes
    # (benchmarks/contact_counts.py). The deepest N kept: fewer constraint rows.
    "f32-dt5-maxcon16": V(max_contact_points=16, timestep=0.005),
    "f32-dt5-maxcon24": V(max_contact_points=24, timestep=0.005),
    "f32-dt5-maxcon32": V(max_contact_points=32, timestep=0.005),
    "f32-maxcon16-solver2": V(iterations=2, ls_iterations=4, max_contact_points=16),
    # MJX's broad phase: in each group of self-collision pairs one collision
    # function handles (3 box-box, 8 capsule-box, 7 capsule-capsule), keep the N
    # whose bounding spheres are nearest. For speed only: under random actions a
    # touching pair ranks up to 3 (box-box), 6 (capsule-box) and 5
    # (capsule-capsule) on MuJoCo C, so these caps lose self-collision contacts
    # (benchmarks/contact_counts.py, docs/results/standup/contact_counts_dt5.json).
    "f32-maxcon16-maxpairs1": V(max_contact_points=16, max_geom_pairs=1),
    "f32-maxcon16-maxpairs2": V(max_contact_points=16, max_geom_pairs=2),
    "f32-maxcon16-maxpairs1-solver2": V(
        iterations=2, ls_iterations=4, max_contact_points=16, max_geom_pairs=1
    ),
    # The solver's other forms: conjugate gradient (no Hessian to factor) and
    # elliptic friction cones (3 rows a contact, not 4).
    "f32-maxcon16-cg": V(max_contact_points=16, solver="CG"),
    "f32-maxcon16-elliptic": V(max_contact_points=16, cone="ELLIPTIC"),
    # For timing only, the most that making the self-collision pairs cheaper can
    # buy: the cap without the 18 pairs (self-collision would go unseen).
    "f32-maxcon16-nopairs": V(max_contact_points=16, pairs=False),
    # The other levers under the cap: the self-collision pairs without
    # friction (condim 1: one row a contact, not four; a self-collision ends the
    # episode), no joint friction loss (18 rows fewer: a physics change), and the
    # one sensor off (nothing reads it).
    "f32-maxcon16-paircondim1": V(max_contact_points=16, pair_condim=1),
    "f32-maxcon16-nofrictionloss": V(max_contact_points=16, frictionloss=False),
    "f32-maxcon16-nosensor": V(max_contact_points=16, sensor=False),
}


def variant_xml(v: Variant) -> str:
    """The model file of a variant (a temporary MJCF written by MjSpec)."""
    import mujoco

    from mjx_standup.sim import constants as C

    spec = mujoco.MjSpec.from_file(str(C.MODEL_XML))
    if v.iterations is not None:
        spec.option.iterations = v.iterations
    if v.ls_iterations is not None:
        spec.option.ls_iterations = v.ls_iterations
    if v.timestep is not None:
        spec.option.timestep = C.check_timestep(v.timestep)
    if v.solver is not None:
        spec.option.solver = getattr(mujoco.mjtSolver, f"mjSOL_{v.solver}")
    if v.cone is not None:
        spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{v.cone}")
    if not v.pairs:
        for p in list(spec.pairs):
            spec.delete(p)
    if v.pair_condim is not None:
        for p in spec.pairs:
            p.condim = v.pair_condim
    if not v.frictionloss:
        for j in spec.joints:
            j.frictionloss = 0.0
    if not v.sensor:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
    for name in ("max_contact_points", "max_geom_pairs"):
        value = getattr(v, name)
        if value is not None:
            num = spec.add_numeric()
            num.name = name
            num.data = [float(value)]
    spec.compile()
    path = os.path.join(tempfile.mkdtemp(), "bioloid.xml")
    # Asset paths (meshes, none today) stay relative to the original model.
    spec.modelfiledir = os.path.dirname(str(C.MODEL_XML))
    with open(path, "w") as f:
        f.write(spec.to_xml())
    return path


def _median_time(fn, *args, repeats=20):
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _robots(batch: int, actions: int, contacts: int | None = None):
    """(the MJX environment, the data of `batch` robots, ±2° joint noise, after
    the first `actions` scripted actions: 0 is the supine start)."""
    import jax
    import jax.numpy as jnp

    from mjx_standup.sim.env import EnvParams, StandupEnv
    from mjx_standup.sim.scripted import SCRIPTED

    env = StandupEnv(max_contacts=contacts)
    params = EnvParams.default(joint_noise=math.radians(2.0))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
    for a in SCRIPTED[:actions]:
        state = step(state, jnp.full(batch, a, jnp.int32), params)
    return env, state.data


def breakdown(batch: int, contacts: int | None = None) -> dict:
    """Seconds per batched call of each MJX stage, on robots mid stand-up, with
    `contacts` MJX contact slots (None: the product's default; 0: every slot)."""
    import jax
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver

    env, d = _robots(batch, actions=6, contacts=contacts)
    m = env.mx

    def smooth_part(d):
        d = smooth.kinematics(m, d)
        d = smooth.com_pos(m, d)
        d = smooth.crb(m, d)
        return smooth.factor_m(m, d)

    def vel_act_acc(d):
        d = forward.fwd_velocity(m, d)
        d = forward.fwd_actuation(m, d)
        return forward.fwd_acceleration(m, d)

    stages = {
        "smooth (kinematics, com, crb, factor_m)": smooth_part,
        "collision": lambda d: collision_driver.collision(m, d),
        "make_constraint": lambda d: constraint.make_constraint(m, d),
        "velocity + actuation + acceleration": vel_act_acc,
        "solver": lambda d: solver.solve(m, d),
        "integrate (euler)": lambda d: forward.euler(m, d),
        "whole mjx.step": lambda d: mjx.step(m, d),
    }
    d = jax.jit(jax.vmap(lambda d: forward.forward(m, d)))(d)
    out = {}
    for name, fn in stages.items():
        f = jax.jit(jax.vmap(fn))
        out[name] = _median_time(f, d)
    parts = sum(v for k, v in out.items() if k != "whole mjx.step")
    ncon = int(np.asarray(d._impl.contact.dist).shape[-1])
    nefc = int(np.asarray(d._impl.efc_J).shape[-2])
    return dict(
        batch=batch,
        seconds=out,
        sum_of_stages=parts,
        contacts_per_robot=ncon,
        constraint_rows_per_robot=nefc,
        steps_per_s_whole=batch / out["whole mjx.step"],
    )


def collision_groups(batch: int) -> list[dict]:
    """Seconds per batched call of each of MJX's collision functions (one per
    group of geom-type pairs), on `batch` robots at the supine start, and of
    the whole collision stage: which pairs the collision time goes to."""
    import jax
    import mujoco
    from mujoco.mjx._src import collision_driver

    env, d = _robots(batch, actions=0)
    m = env.mx
    one = jax.tree_util.tree_map(lambda x: x[0], d)
    rows = []
    for key, contact in collision_driver._contact_groups(m, one).items():
        fn = collision_driver._COLLISION_FUNC[key.types]
        geom = contact.geom

        def alone(dd, fn=fn, key=key, geom=geom):
            return fn(m, dd, key, geom)

        call = jax.jit(jax.vmap(alone))
        names = [mujoco.mjtGeom(t).name.removeprefix("mjGEOM_") for t in key.types]
        rows.append(
            dict(
                types="-".join(names),
                pairs=int(geom.shape[0]),
                contacts=int(fn.ncon * geom.shape[0]),
                seconds=_median_time(call, d, repeats=10),
            )
        )
    whole = jax.jit(jax.vmap(lambda dd: collision_driver.collision(m, dd)))
    rows.append(
        dict(types="whole collision", seconds=_median_time(whole, d, repeats=10))
    )
    return rows


def variant_batch(item: str, batch: int) -> tuple[str, int]:
    """(variant, robots) of a `--variants` item: `NAME` or `NAME@N`."""
    name, _, n = item.partition("@")
    if name not in VARIANTS:
        raise SystemExit(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")
    if not n:
        return name, batch
    if not n.isdigit() or int(n) < 1:
        raise SystemExit(f"variant {item!r}: the robots after '@' must be a count >= 1")
    return name, int(n)


def play(variant: str, batch: int, base_outcome=None) -> dict:
    import jax
    import jax.numpy as jnp
    import mujoco

    from mjx_standup import set_dtype
    from mjx_standup.sim import task
    from mjx_standup.sim.env import EnvParams, StandupEnv, per_robot
    from mjx_standup.sim.scripted import SCRIPTED

    v = VARIANTS[variant]
    set_dtype(v.dtype)
    path = variant_xml(v)
    # The variant's contact cap, else every slot (MJX's own; the numbers of the
    # variants without a cap before the cap became the product's default).
    env = StandupEnv(model_path=path, max_contacts=v.max_contact_points or 0)
    rng = np.random.default_rng(0)
    one = EnvParams.default(joint_noise=math.radians(2.0))
    params = per_robot(one, batch)
    params = dataclasses.replace(
        params,
        friction_scale=jnp.asarray(rng.uniform(0.8, 1.2, batch), jnp.float32),
    )
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    t0 = time.perf_counter()
    state = reset(keys, params)
    jax.block_until_ready(step(state, jnp.full(batch, SCRIPTED[0], jnp.int32), params))
    compile_s = time.perf_counter() - t0
    state = reset(keys, params)
    jax.block_until_ready(state)
    computed = useful = 0
    t0 = time.perf_counter()
    for a in SCRIPTED:
        state = step(state, jnp.full(batch, a, jnp.int32), params)
        periods = np.asarray(state.periods)
        computed += int(periods.max()) * env.substeps * batch
        useful += int(periods.sum()) * env.substeps
    seconds = time.perf_counter() - t0
    outcome = np.asarray(state.outcome)
    row = dict(
        variant=variant,
        **dataclasses.asdict(v),
        model_iterations=int(env.mj_model.opt.iterations),
        model_ls_iterations=int(env.mj_model.opt.ls_iterations),
        model_pairs=int(env.mj_model.npair),
        model_solver=mujoco.mjtSolver(int(env.mj_model.opt.solver)).name,
        model_cone=mujoco.mjtCone(int(env.mj_model.opt.cone)).name,
        contacts_per_robot=int(np.asarray(state.data._impl.contact.dist).shape[-1]),
        batch=batch,
        compile_s=compile_s,
        seconds=seconds,
        computed_steps_s=computed / seconds,
        useful_steps_s=useful / seconds,
        goal_rate=float(np.mean(outcome == task.GOAL)),
        outcomes={
            (task.OUTCOMES[o] if o != task.RUNNING else "incomplete"): int(n)
            for o, n in zip(*np.unique(outcome, return_counts=True))
        },
    )
    if base_outcome is not None:
        row["differs_from_base"] = int(np.sum(outcome != base_outcome))
    return row, outcome


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=8192)
    ap.add_argument(
        "--variants",
        default="f32,f32-solver2,f32-maxcon16,f32-solver1,f32-solver1-maxcon16,"
        "f32-maxpairs8,f32-nopairs,f32-both,f64",
    )
    ap.add_argument("--breakdown-batch", type=int, default=8192)
    ap.add_argument("--no-breakdown", action="store_true")
    ap.add_argument(
        "--breakdown-contacts",
        type=int,
        default=None,
        help="MJX contact slots of the breakdown (default: the product's; 0: all)",
    )
    ap.add_argument(
        "--collision-groups-batch",
        type=int,
        default=0,
        help="also time each collision function alone on N robots (0: no)",
    )
    ap.add_argument("--budget", type=float, default=520.0, help="seconds")
    ap.add_argument("--out", default="levers.jsonl")
    args = ap.parse_args(argv)
    # Every item checked before the first compile.
    items = [variant_batch(i, args.batch) for i in args.variants.split(",")]
    start = time.perf_counter()
    import jax
    import mujoco

    def emit(obj):
        obj = dict(obj, elapsed_s=time.perf_counter() - start)
        print(json.dumps(obj), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(obj) + "\n")

    emit(
        dict(
            info=True,
            date=time.strftime("%Y-%m-%d %H:%M"),
            device=str(jax.devices()[0]),
            jax=jax.__version__,
            mujoco=mujoco.__version__,
        )
    )
    if not args.no_breakdown:
        from mjx_standup import set_dtype

        set_dtype("float32")
        emit(
            dict(
                breakdown=breakdown(args.breakdown_batch, args.breakdown_contacts),
                breakdown_contacts=args.breakdown_contacts,
            )
        )
    if args.collision_groups_batch:
        from mjx_standup import set_dtype

        set_dtype("float32")
        emit(dict(collision_groups=collision_groups(args.collision_groups_batch)))
    base = None
    for v, batch in items:
        if time.perf_counter() - start > args.budget:
            emit(dict(skipped=v, batch=batch, reason="budget"))
            continue
        try:
            row, outcome = play(v, batch, base if batch == args.batch else None)
        except Exception as e:  # one variant's failure must not lose the others
            emit(dict(variant=v, error=f"{type(e).__name__}: {e}"[:500]))
            continue
        if base is None and batch == args.batch:
            base = outcome
        emit(row)


if __name__ == "__main__":
    main()
