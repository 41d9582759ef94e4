"""Matrix-product precision on a GPU: every path the GPU runs, at three precisions, against a CPU.

    python -m experiments.paper.precision_audit --out experiments/results/precision_audit.json
    python -m experiments.paper.precision_audit --quick --out /tmp/precision_audit.json  # CPU smoke

Settings, each traced and compiled afresh (precision is read at trace time): ``default``
(``ddhrl.stroker.precision.PHYSICS = None``: JAX's default, reduced-precision products on a GPU),
``highest`` (``jax.default_matmul_precision("highest")`` around everything) and ``scoped``
(``PHYSICS = "highest"``, only around kinematics and physics: the shipped code). Each path is
measured against a reference computed here on the CPU, whose float32 products are exact: the
shipped pair in MJX (against native MuJoCo), forward kinematics (against float64 NumPy), the IK
step, the rasteriser and its gradient, the shipped Commander's SAC networks and losses, and the
discriminator. The JSON is rewritten after every row, so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from ddhrl import data
from ddhrl.commander import discriminator
from ddhrl.core import canvas
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.sac.losses import Transition, make_losses
from ddhrl.sac.networks import init_params
from ddhrl.stroker import ik, precision, robot
from ddhrl.stroker.env import goal_position
from experiments.common import machine_info, print_table, time_call, write_json

SETTINGS = ("default", "highest", "scoped")
SIZES = {"limit": 256, "strokes": None, "poses": 4096, "batch": 256}
QUICK = {"limit": 2, "strokes": 2, "poses": 64, "batch": 8}
CPU = jax.devices("cpu")[0]


@contextlib.contextmanager
def setting(name: str):
    """``name``'s precision, with every jit cache emptied on the way in and out."""
    saved, precision.PHYSICS = precision.PHYSICS, ("highest" if name == "scoped" else None)
    jax.clear_caches()
    try:
        with jax.default_matmul_precision("highest") if name == "highest" else \
                contextlib.nullcontext():
            yield
    finally:
        precision.PHYSICS = saved
        jax.clear_caches()


def run_on(device, fn, *args):
    """``fn(*args)`` jitted, its inputs placed on ``device`` (so it runs there); host arrays."""
    return jax.device_get(jax.jit(fn)(*jax.device_put(args, device)))


def rel(a, b) -> float:
    """``|a - b| / |b|`` over all leaves of two pytrees (float64)."""
    a, b = (np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree.leaves(t)])
            for t in (a, b))
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-30))


def max_abs(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


DEPLOYED = ("pos_error_mm", "angle_error_deg", "rel_l2_real", "sketches_per_s")


def deploy_pair(pair: policy.Pair, sim: str, targets, strokes) -> deploy.Result:
    """``pair`` on ``targets`` in one batch (compile excluded from its sketches/s)."""
    config = rollout.RolloutConfig(sim=sim, strokes=strokes)
    return deploy.Deployer(pair, config).evaluate(targets, batch=len(targets.images))


def deployment_path(ctx: dict):
    """The shipped pair in MJX on the default device, against native MuJoCo on the CPU."""
    pair = ctx["pair"]
    targets = data.load("builtin:test", size=pair.commander.config.env.size, limit=ctx["limit"])
    start = time.perf_counter()
    with jax.default_device(CPU):  # the policies and the IK step too
        on_cpu = policy.Pair(*(p._replace(actor_params=jax.device_put(p.actor_params, CPU))
                               for p in pair))
        ref = deploy_pair(on_cpu, "mujoco", targets, ctx["strokes"])
    yield "native_cpu", {**{k: ref.metrics[k] for k in DEPLOYED},
                         "seconds": time.perf_counter() - start}

    def measure():
        out = deploy_pair(pair, "mjx", targets, ctx["strokes"])
        executed = [np.asarray(x.sketches.executed) > 0.5 for x in (out, ref)]
        both = executed[0] & executed[1]  # the tip traces of strokes both executed
        gap = 1000 * np.linalg.norm(out.sketches.tip_trace - ref.sketches.tip_trace, axis=-1)
        return {**{k: out.metrics[k] for k in DEPLOYED},
                "trace_max_mm": float(gap[both].max()), "trace_mean_mm": float(gap[both].mean()),
                "executed_differs": int(np.sum(executed[0] != executed[1]))}

    yield from settings_of(measure)


def flange_f64(arm: robot.Robot, q: np.ndarray) -> np.ndarray:
    """``arm.flange_pose`` by native MuJoCo's kinematics of the arm's model, float64: ``q``
    (N, n) -> (N, 4, 4)."""
    data, poses = mujoco.MjData(arm.model), np.tile(np.eye(4), (len(q), 1, 1))
    for pose, x in zip(poses, q, strict=True):
        data.qpos[: arm.joint_count] = x
        mujoco.mj_kinematics(arm.model, data)
        site = data.site(arm.arm.flange_site)
        pose[:3, :3], pose[:3, 3] = site.xmat.reshape(3, 3), site.xpos
    return poses


def pose_errors(pose: np.ndarray, ref: np.ndarray) -> dict:
    """Position (mm) and rotation-angle (deg) errors of ``pose`` against ``ref`` (N, 4, 4)."""
    pos = 1000 * np.linalg.norm(pose[:, :3, 3] - ref[:, :3, 3], axis=-1)
    r = np.swapaxes(pose[:, :3, :3].astype(np.float64), 1, 2) @ ref[:, :3, :3]
    skew = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1)
    angle = np.degrees(np.arctan2(0.5 * np.linalg.norm(skew, axis=-1),
                                  0.5 * (np.trace(r, axis1=1, axis2=2) - 1)))
    return {"pos_max_mm": float(pos.max()), "pos_mean_mm": float(pos.mean()),
            "rot_max_deg": float(angle.max()), "rot_mean_deg": float(angle.mean())}


def kinematics_path(ctx: dict):
    """The arm's ``flange_pose`` on random joint vectors within the limits, against native
    MuJoCo's float64."""
    rng = np.random.default_rng(0)
    arm = robot.of(ctx["pair"].stroker.config.env)
    q = rng.uniform(arm.lower, arm.upper, (ctx["poses"], arm.joint_count)).astype(np.float32)
    ref = flange_f64(arm, q.astype(np.float64))
    fk = jax.vmap(arm.flange_pose)
    yield "cpu", timed(lambda: pose_errors(run_on(CPU, fk, q), ref))
    yield from settings_of(lambda: pose_errors(run_on(ctx["device"], fk, q), ref))


def ik_inputs(config, n: int):
    """(q, target) pairs as the Stroker meets them: near an initial pose, a goal in its square."""
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    arm = robot.of(config)
    poses = jnp.asarray(arm.initial_poses, jnp.float32)
    q = poses[jax.random.randint(keys[0], (n,), 0, len(poses))]
    q = q + jax.random.uniform(keys[1], q.shape, minval=-0.1, maxval=0.1)
    goals = jax.random.uniform(keys[2], (n, 3))
    starts = jax.vmap(lambda x: arm.kinematic_tip(x)[0])(q)
    return q, jax.vmap(lambda s, g: goal_position(s, g, config))(starts, goals)


def ik_path(ctx: dict):
    """``ik.ik_dq`` on the default device against the CPU (rad)."""
    config = ctx["pair"].stroker.config.env
    with jax.default_device(CPU):
        q, target = jax.device_get(ik_inputs(config, ctx["poses"]))
    step = jax.vmap(lambda q, t: ik.ik_dq(q, t, config, config.ik_iterations))
    ref = run_on(CPU, step, q, target)

    def measure():
        dq = run_on(ctx["device"], step, q, target)
        return {"dq_max_rad": max_abs(dq, ref), "dq_mean_rad": float(np.mean(np.abs(dq - ref)))}

    yield from settings_of(measure)


def canvas_path(ctx: dict):
    """``ddhrl.core.canvas.render_segments`` of random strokes, and a loss's gradient w.r.t.
    their ends."""
    rng = np.random.default_rng(2)
    shape, n = (42, 42), ctx["batch"]
    p0, p1 = (rng.uniform(0, 42, (n, 8, 2)).astype(np.float32) for _ in range(2))
    down, weights = (rng.uniform(0, 1, (n, 8)) > 0.3), rng.uniform(0, 1, shape).astype(np.float32)

    def fn(p0, p1, down, weights):
        render = jax.vmap(lambda a, b, d: canvas.render_segments(a, b, d, shape))
        loss = lambda a, b: jnp.sum(render(a, b, down) * weights)  # noqa: E731
        return render(p0, p1, down), jax.grad(loss, argnums=(0, 1))(p0, p1)

    args = (p0, p1, down, weights)
    ref = run_on(CPU, fn, *args)

    def measure():
        img, grad = run_on(ctx["device"], fn, *args)
        return {"canvas_max_abs": max_abs(img, ref[0]), "grad_rel": rel(grad, ref[1])}

    yield from settings_of(measure)


def sac_path(ctx: dict):
    """The shipped Commander's actor on random observations; its SAC loss and gradient on a
    random batch (critic freshly initialised), and the time of a jitted gradient step."""
    commander = ctx["pair"].commander
    networks, n = commander.networks, ctx["batch"]
    _, critic = init_params(networks, jax.random.PRNGKey(3))
    loss_fn, _ = make_losses(networks, commander.config.sac)
    rng = np.random.default_rng(3)
    obs, next_obs = (rng.uniform(0, 1, (n, *networks.obs_shape)).astype(np.float32)
                     for _ in range(2))
    action = rng.uniform(-1, 1, (n, networks.action_size)).astype(np.float32)
    batch = Transition(obs, action, rng.normal(size=n).astype(np.float32),
                       np.ones(n, np.float32), next_obs)
    args = (critic, commander.actor_params, batch)

    def grad_step(critic, actor, batch):
        """The actor's (loc, scale) at ``batch.obs``, and the SAC loss and its gradient."""
        (loss, _), grads = jax.value_and_grad(loss_fn, argnums=(0, 1), has_aux=True)(
            critic, actor, critic, 0.1, batch, jax.random.PRNGKey(4))
        return networks.actor.apply(actor, batch.obs), loss, grads

    ref = run_on(CPU, grad_step, *args)

    def measure():
        device_args, step = jax.device_put(args, ctx["device"]), jax.jit(grad_step)
        out = jax.device_get(step(*device_args))
        return {**{k: rel(a, b) for k, a, b in zip(("actor_rel", "loss_rel", "grad_rel"), out, ref,
                                                   strict=True)},
                "grad_step_ms": 1000 * time_call(step, *device_args)}

    yield from settings_of(measure)


def discriminator_path(ctx: dict):
    """``discriminator.init`` and its scores and rewards on random canvases."""
    config, n = ctx["pair"].commander.config.discriminator, ctx["batch"]
    rng = np.random.default_rng(5)
    prev, now, target = (rng.uniform(0, 1, (n, 42, 42)).astype(np.float32) for _ in range(3))

    def fn(key, prev, now, target):
        state = discriminator.init(config, key, (42, 42))
        return (discriminator.score(config, state, now, target),
                discriminator.reward(config, state, prev, now, target))

    args = (jax.random.PRNGKey(6), prev, now, target)
    ref = run_on(CPU, fn, *args)

    def measure():
        score, reward = run_on(ctx["device"], fn, *args)
        return {"score_rel": rel(score, ref[0]), "reward_rel": rel(reward, ref[1])}

    yield from settings_of(measure)


PATHS = {"kinematics": kinematics_path, "ik": ik_path, "canvas": canvas_path, "sac": sac_path,
         "discriminator": discriminator_path, "deployment": deployment_path}


def timed(measure) -> dict:
    """``measure()``'s measures and the seconds it took (compiles included)."""
    start = time.perf_counter()
    return {**measure(), "seconds": time.perf_counter() - start}


def settings_of(measure):
    """``(setting, measures)`` of ``measure()`` at each of ``SETTINGS``."""
    for name in SETTINGS:
        with setting(name):
            row = timed(measure)
        yield name, row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.precision_audit",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--limit", type=int, help=f"deployment targets (default {SIZES['limit']})")
    ap.add_argument("--strokes", type=int, help="Commander steps (default: its episode length)")
    ap.add_argument("--paths", nargs="+", choices=list(PATHS), default=list(PATHS))
    ap.add_argument("--quick", action="store_true", help="a CPU smoke run: " + str(QUICK))
    args = ap.parse_args(argv)
    sizes = {**(QUICK if args.quick else SIZES),
             **{k: v for k, v in (("limit", args.limit), ("strokes", args.strokes)) if v}}
    ctx = {**sizes, "device": jax.devices()[0], "pair": policy.load_pair("pretrained")}
    payload = {"command": "python -m experiments.paper.precision_audit " +
               " ".join(sys.argv[1:] if argv is None else argv),
               "machine": machine_info(), "device_kind": jax.devices()[0].device_kind,
               "global_matmul_precision": jax.config.jax_default_matmul_precision,
               "sizes": sizes, "paths": {}}
    for name in args.paths:
        payload["paths"][name] = rows = {}
        for label, row in PATHS[name](ctx):
            rows[label] = row
            write_json(args.out, payload)
            print(f"precision_audit: {name} {label}: {row['seconds']:.1f} s", flush=True)
    for name, rows in payload["paths"].items():
        print(f"\n{name}")
        columns = list(dict.fromkeys(k for r in rows.values() for k in r))
        print_table([{"setting": label, **{c: r.get(c, "") for c in columns}}
                     for label, r in rows.items()], ["setting", *columns])
    tables = args.out.with_suffix(".md")
    tables.write_text(markdown(payload))
    print(f"wrote {args.out} and {tables}")
    return 0


def markdown(payload: dict) -> str:
    """The audit's JSON as one Markdown table a path (a row a setting), with its provenance."""
    machine = payload["machine"]
    lines = [f"# Matrix-product precision audit: {payload['device_kind']}", "",
             f"`{payload['command']}` at commit {machine.get('commit', '?')}, sizes "
             f"{payload['sizes']}. Generated from the JSON beside this file.", ""]
    for name, rows in payload["paths"].items():
        columns = list(dict.fromkeys(k for r in rows.values() for k in r))
        lines += [f"## {name}", "", "| setting | " + " | ".join(columns) + " |",
                  "|---|" + "---:|" * len(columns)]
        lines += [f"| {label} | " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |"
                  for label, r in rows.items()]
        lines.append("")
    return "\n".join(lines)


def _cell(value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


if __name__ == "__main__":
    sys.exit(main())
