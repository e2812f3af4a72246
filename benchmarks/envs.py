"""Environment throughput: env-steps/s vs num_envs for the jaxvm tasks' faces and their peers.

Series (same task object, uniform random actions in [-1, 1], float32):

- ``loop``: our on-device loop, ``jit(lax.scan(K x AutoReset.step))`` with the actions drawn on
  device and autoreset (NEXT_STEP) inside: no host round trip in K steps. The episodes start
  staggered (each env's step counter uniform in ``[0, max_episode_steps)``, the steady state of a
  long run: about ``num_envs / max_episode_steps`` truncations per step, plus the terminations);
  ``--synchronized`` starts them all at step 0. ``loop_ends_per_step`` reports the measured mean
  number of episode ends per step, ``--reset-chunk`` sets ``AutoReset``'s gathered-reset size.
- ``vector_env``: ``gymnasium.utils.performance.benchmark_vector_step`` on
  ``envs.vector_env.JaxvmVectorEnv`` (numpy actions sampled on the host, numpy results: one host
  round trip per step).
- ``gymnasium_functional``: the same utility on Gymnasium's ``FunctionalJaxVectorEnv`` wrapping the
  same task through a ``FuncEnv`` adapter, each function ``jit``-ed as Gymnasium's own JAX envs
  do; its autoreset reads ``jnp.any(done)`` on the host and compiles a reset per distinct number
  of ended envs.
- ``mjx``: the MJX version of SpaceArm's physics, ``jit(lax.scan(K x substeps x mjx.step))`` on
  ``jaxvm.to_mjcf(model)`` (gravity off, contacts off, RK4 at dt/substeps, the same joint torques
  through ``qfrc_applied``), reward ``-|p_ee - target|`` from ``site_xpos``; no observation and no
  autoreset: physics only (SpaceArm's own step integrates with RKMK4).

Per size the series run in the order loop, mjx, vector_env, gymnasium_functional (the physics
pair first), and the JSON is rewritten after each, so a run cut off by a time limit keeps them.

Compile time is excluded from ``loop`` and ``mjx`` (reported as ``*_compile_s``), included in the
Gymnasium-utility series (they warm up with one step, as Gymnasium's benchmark does).

    python -m benchmarks.envs --quick --out /tmp/envs_bench          # CPU smoke (3 CPU-minutes, mostly compiles)
    python -m benchmarks.envs --out benchmarks/results               # GPU: num_envs 1 .. 2^16
    python -m benchmarks.envs --series loop,mjx --log2-step 2 --out DIR   # a subset, every other size
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
from gymnasium.experimental.functional import FuncEnv
from gymnasium.utils.performance import benchmark_vector_step

import envs
from benchmarks.core import compile_fn, mjx_data, mjx_setup, time_compiled
from envs.gym_env import task_spaces
from envs.vector_env import JaxvmVectorEnv
from envs.wrappers import AutoReset

QUICK_TASK_KWARGS = dict(integrator="euler", substeps=1)  # --quick: a cheap-to-compile smoke configuration


def _mujoco_version():
    import mujoco  # imported by the mjx series anyway; here only for the record
    return mujoco.__version__


# -- our on-device loop ----------------------------------------------------------------------------
def scan_loop(wrapper: AutoReset, steps: int):
    """``(VecState, key) -> (VecState, summed rewards, episode ends)``: K autoresetting steps on device."""
    def loop(vs, key):
        n, a = vs.autoreset.shape[0], wrapper.env.action_size

        def body(vs, k):
            vs, tr = wrapper.step(vs, jax.random.uniform(k, (n, a), jnp.float32, -1.0, 1.0))
            return vs, (tr.reward.sum(), jnp.sum(tr.terminated | tr.truncated))

        vs, (rewards, ends) = jax.lax.scan(body, vs, jax.random.split(key, steps))
        return vs, rewards.sum(), ends.sum()

    return loop


def staggered(vs, max_episode_steps: int, key):
    """``vs`` with each env's step counter (and episode length) uniform in [0, max_episode_steps)."""
    steps = jax.random.randint(key, vs.episode_length.shape, 0, max_episode_steps, jnp.int32)
    return dataclasses.replace(vs, env=dataclasses.replace(vs.env, steps=steps), episode_length=steps)


# -- Gymnasium's FunctionalJaxVectorEnv on the same task ---------------------------------------------
@jax.tree_util.register_pytree_node_class
class AtTree:
    """A pytree with the ``state.at[idx].set(new)`` that FunctionalJaxVectorEnv applies to its state."""

    def __init__(self, tree):
        self.tree = tree

    def tree_flatten(self):
        return (self.tree,), None

    @classmethod
    def tree_unflatten(cls, _, children):
        return cls(children[0])

    @property
    def at(self):
        outer = self

        class _Index:
            def __getitem__(self, idx):
                class _Set:
                    @staticmethod
                    def set(new):
                        return AtTree(jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y), outer.tree, new.tree))
                return _Set()

        return _Index()


class TaskFuncEnv(FuncEnv):
    """A Gymnasium ``FuncEnv`` view of a jaxvm FunctionalEnv (reset draws randomised params)."""

    def __init__(self, task):
        super().__init__()
        self.task = task
        self.observation_space, self.action_space = task_spaces(task)

    def initial(self, rng, params=None):
        k_params, k_env = jax.random.split(rng)
        return AtTree(self.task.reset(k_env, self.task.sample_params(k_params)))

    def transition(self, state, action, rng, params=None):
        return AtTree(self.task.step(state.tree, action))

    def observation(self, state, rng, params=None):
        return state.tree.obs

    def reward(self, state, action, next_state, rng, params=None):
        return next_state.tree.reward

    def terminal(self, state, rng, params=None):
        return state.tree.terminated


def gymnasium_functional_env(task, num_envs):
    from gymnasium.envs.functional_jax_env import FunctionalJaxVectorEnv

    func = TaskFuncEnv(task)
    func.transform(jax.jit)  # as gymnasium.envs.phys2d's JAX vector envs do; the vector env adds vmap
    return FunctionalJaxVectorEnv(func, num_envs, max_episode_steps=task.max_episode_steps)


# -- MJX ---------------------------------------------------------------------------------------------
def mjx_loop(task, mx, ee_site: int, steps: int):
    from mujoco import mjx

    torque_limit = jnp.asarray(task.torque_limit, jnp.float32)

    def loop(d, target, key):
        n = target.shape[0]

        def body(d, k):
            a = jax.random.uniform(k, (n, task.action_size), jnp.float32, -1.0, 1.0)
            tau = jnp.concatenate([jnp.zeros((n, 6), jnp.float32), torque_limit * a], -1)
            d = d.replace(qfrc_applied=tau)
            d = jax.lax.fori_loop(0, task.substeps, lambda _, x: jax.vmap(mjx.step, (None, 0))(mx, x), d)
            return d, -jnp.linalg.norm(d.site_xpos[:, ee_site] - target, axis=-1).sum()

        d, rewards = jax.lax.scan(body, d, jax.random.split(key, steps))
        return d, rewards.sum()

    return loop


def bench_mjx(task, states, steps, reps, min_rep_s):
    import mujoco

    mj, mx = mjx_setup(task.model, task.dt / task.substeps)
    full = jax.vmap(task.physics_state)(states)
    n = full.q.shape[0]
    d = mjx_data(mj, mx, task.model, full, jnp.zeros((n, task.model.nv), jnp.float32))
    ee = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, task.end_effector)
    if ee < 0:
        raise ValueError(f"MJX benchmark needs the end effector {task.end_effector!r} as a site of the MJCF")
    args = (d, states.params["target"], jax.random.PRNGKey(1))
    fn, compile_s = compile_fn(mjx_loop(task, mx, ee, steps), *args)
    sec, times, inner = time_compiled(fn, [args], reps, min_rep_s)
    return dict(steps_per_s=n * steps / sec, compile_s=compile_s, times=times, inner=inner)


# -- driver ------------------------------------------------------------------------------------------
def run(task_name, task_kwargs, sizes, steps, reps, min_rep_s, duration, series, synchronized=False,
        reset_chunk=None, on_row=None, functional_max_envs=4096):
    """One row of env-steps/s per num_envs in ``sizes``; ``on_row(rows)`` after each series (partial
    results). ``gymnasium_functional`` runs up to ``functional_max_envs`` envs: its autoreset
    compiles a reset for every distinct number of ended envs, which grows with the batch."""
    report = on_row or (lambda rows: None)
    task = envs.make_functional(task_name, **task_kwargs)
    rows = []
    for n in sizes:
        row = dict(num_envs=n)
        wrapper = AutoReset(task, reset_chunk=reset_chunk)
        vs, _ = jax.jit(wrapper.init, static_argnums=1)(jax.random.PRNGKey(0), n)
        if "loop" in series:
            vs_loop = vs if synchronized else staggered(vs, task.max_episode_steps, jax.random.PRNGKey(2))
            fn, row["loop_compile_s"] = compile_fn(scan_loop(wrapper, steps), vs_loop, jax.random.PRNGKey(1))
            sec, row["loop_times"], _ = time_compiled(fn, [(vs_loop, jax.random.PRNGKey(1))], reps, min_rep_s)
            row["loop"] = n * steps / sec
            row["loop_ends_per_step"] = float(fn(vs_loop, jax.random.PRNGKey(1))[2]) / steps
        report(rows + [row])
        if "mjx" in series and task_name == "SpaceArm":
            m = bench_mjx(task, vs.env, steps, reps, min_rep_s)
            row.update(mjx=m["steps_per_s"], mjx_compile_s=m["compile_s"], mjx_times=m["times"])
        report(rows + [row])
        if "vector_env" in series:
            vec = JaxvmVectorEnv(task, n)
            row["vector_env"] = benchmark_vector_step(vec, target_duration=duration, seed=0)
        report(rows + [row])
        if "gymnasium_functional" in series and n <= functional_max_envs:
            row["gymnasium_functional"] = benchmark_vector_step(gymnasium_functional_env(task, n),
                                                                target_duration=duration, seed=0)
        rows.append(row)
        report(rows)
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
                       if not k.endswith("_times")), flush=True)
    return rows


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    rows = result["rows"]
    for key in ("loop", "vector_env", "gymnasium_functional", "mjx"):
        pts = [(r["num_envs"], r[key]) for r in rows if key in r]
        if pts:
            ax.loglog(*zip(*pts, strict=True), "o-", label=key)
    ax.set_xlabel("num_envs")
    ax.set_ylabel("env-steps/s")
    ax.set_title(f"{result['task']} on {result['device']}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="SpaceArm", choices=sorted(envs.TASKS))
    ap.add_argument("--quick", action="store_true", help="CPU smoke run: small batches, short timings")
    ap.add_argument("--max-log2", type=int, default=None, help="largest num_envs = 2^k (default 16, quick 4)")
    ap.add_argument("--min-log2", type=int, default=None, help="smallest num_envs = 2^k (default 0, quick 1)")
    ap.add_argument("--log2-step", type=int, default=None, help="k increment (default 1, quick 3)")
    ap.add_argument("--steps", type=int, default=None, help="K steps per scanned call (default 100, quick 10)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--min-rep-s", type=float, default=0.05)
    ap.add_argument("--duration", type=float, default=None, help="seconds per Gymnasium benchmark (default 5)")
    ap.add_argument("--series", default="loop,vector_env,gymnasium_functional,mjx")
    ap.add_argument("--synchronized", action="store_true", help="loop: all episodes start at step 0")
    ap.add_argument("--reset-chunk", type=int, default=None, help="AutoReset reset_chunk (default: automatic)")
    ap.add_argument("--functional-max-envs", type=int, default=4096,
                    help="largest num_envs for gymnasium_functional (it compiles a reset per number of ended envs)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    args = ap.parse_args(argv)
    max_log2 = args.max_log2 if args.max_log2 is not None else (4 if args.quick else 16)
    steps = args.steps or (10 if args.quick else 100)
    duration = args.duration or (1.0 if args.quick else 5.0)
    reps = 2 if args.quick else args.reps
    min_log2 = args.min_log2 if args.min_log2 is not None else (1 if args.quick else 0)
    sizes = [2**k for k in range(min_log2, max_log2 + 1, args.log2_step or (3 if args.quick else 1))]
    series = args.series.split(",")
    dev = jax.devices()[0]
    device = f"{dev.platform}:{getattr(dev, 'device_kind', '')}"
    print(f"task={args.task} device={device} sizes={sizes} steps={steps}", flush=True)
    t0 = time.time()
    task_kwargs = QUICK_TASK_KWARGS if args.quick else {}
    os.makedirs(args.out, exist_ok=True)
    subset = "" if args.series == ap.get_default("series") else "_" + args.series.replace(",", "_")
    tag = (f"envs_{args.task}_{dev.platform}" + ("_quick" if args.quick else "")
           + ("_sync" if args.synchronized else "") + subset)

    def write(rows):  # after every row: a run cut off by a time limit keeps what it measured
        result = dict(task=args.task, task_kwargs=task_kwargs, device=device, host=platform.node(),
                      jax=jax.__version__, mujoco=_mujoco_version(), steps_per_call=steps, series=series,
                      synchronized=args.synchronized, reset_chunk=args.reset_chunk, rows=rows, wall_s=time.time() - t0)
        with open(os.path.join(args.out, tag + ".json"), "w") as f:
            json.dump(result, f, indent=1)
        return result

    rows = run(args.task, task_kwargs, sizes, steps, reps, args.min_rep_s, duration, series, args.synchronized,
               args.reset_chunk, on_row=write, functional_max_envs=args.functional_max_envs)
    result = write(rows)
    plot(result, os.path.join(args.out, tag + ".png"))
    print(f"wrote {os.path.join(args.out, tag)}.json/.png in {result['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
