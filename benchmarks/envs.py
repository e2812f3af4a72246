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

The sizes run in the order given (``--sizes``, or ``--min-log2 .. --max-log2``), the physics pair
(loop, mjx) of every size first, then vector_env and gymnasium_functional of every size; the JSON
is rewritten after each series, so a run cut off by a time limit keeps what it measured, and no
series starts past ``--budget-s``. Each series compiles its own program per size (about 30-45 s on
a GPU, 20-60 s on the 2-core CPU): on a GPU (``--compile-workers``, default 12 there) every size's
programs are traced first and compiled concurrently in threads, and the Gymnasium envs warm up in
up to 4 more threads while the physics pair is timed; on the CPU each size compiles in turn.

Compile time is excluded from ``loop`` and ``mjx`` (reported as ``*_compile_s``, with the
concurrent compiles' contention in it) and from the Gymnasium-utility series (they warm up with one
reset and one step, as Gymnasium's benchmark does: ``*_warmup_s``); the resets that
``FunctionalJaxVectorEnv`` compiles while it runs are in its time. ``*_wall_s`` is the time from
the start to each result; ``cache_hits`` counts the programs loaded from a persistent compilation
cache (``JAX_COMPILATION_CACHE_DIR``), whose ``*_compile_s`` are then load times.

    python -m benchmarks.envs --quick --out /tmp/envs_bench          # CPU smoke (3 CPU-minutes, mostly compiles)
    python -m benchmarks.envs --out benchmarks/results               # GPU: num_envs 1 .. 2^16
    python -m benchmarks.envs --series loop,mjx --log2-step 2 --out DIR   # a subset, every other size
    python -m benchmarks.envs --series loop,mjx,gymnasium_functional --sizes 65536 16384 4096 1024 256 \
        --functional-max-envs 1024 --steps 10 --duration 3 --budget-s 115 --out $OUT   # GPU stage envs_sweep
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
from gymnasium.experimental.functional import FuncEnv
from gymnasium.utils.performance import benchmark_vector_step

import envs
from benchmarks.compile_ppo import Events
from benchmarks.core import compile_pool, compile_timed, default_compile_workers, mjx_data, mjx_setup, time_compiled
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
class MJXPhysics:
    """SpaceArm's physics in MJX (the ``mjx`` series): ``jaxvm.to_mjcf(task.model)`` at the substep
    ``task.dt / task.substeps`` (``benchmarks.core.mjx_setup``), the end effector as a site."""

    def __init__(self, task):
        import mujoco

        self.task = task
        self.mj, self.mx = mjx_setup(task.model, task.dt / task.substeps)
        self.ee_site = mujoco.mj_name2id(self.mj, mujoco.mjtObj.mjOBJ_SITE, task.end_effector)
        if self.ee_site < 0:
            raise ValueError(f"MJX benchmark needs the end effector {task.end_effector!r} as a site of the MJCF")

    def inputs(self, states):
        """``(mjx.Data, targets)`` of a batch of the task's states (traceable: jit it beside the rest)."""
        full = jax.vmap(self.task.physics_state)(states)
        d = mjx_data(self.mj, self.mx, self.task.model, full, jnp.zeros((full.q.shape[0], self.task.model.nv),
                                                                         jnp.float32))
        return d, states.params["target"]

    def loop(self, steps: int):
        """``(d, target, key) -> (d, summed reward)``: K control steps of ``substeps`` ``mjx.step`` each."""
        from mujoco import mjx

        task, mx, ee_site = self.task, self.mx, self.ee_site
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


# -- programs: traced here, compiled in a pool, timed in order ----------------------------------------
def submit(pool, fn, *args):
    """``jit(fn)`` lowered in this thread at ``args`` (arrays or ``jax.ShapeDtypeStruct``), its XLA
    compile handed to ``pool`` (``benchmarks.core.compile_pool``): ``(future of (executable,
    compile s), lower s, the outputs' shapes)``."""
    t = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    lower_s = time.perf_counter() - t
    return pool.submit(compile_timed, lowered), lower_s, lowered.out_info


def size_inputs(wrapper: AutoReset, n: int, parts, synchronized: bool = False, physics: MJXPhysics | None = None):
    """``key -> {part: inputs}`` for ``n`` envs of ``wrapper``'s task, one program for all of a size's
    inputs: ``"loop"``, the autoreset state (episodes staggered unless ``synchronized``);
    ``"mjx"``, ``physics.inputs`` of the same reset states."""
    def make(key):
        vs, _ = wrapper.init(key, n)
        out = {}
        if "loop" in parts:
            out["loop"] = (vs if synchronized
                           else staggered(vs, wrapper.env.max_episode_steps, jax.random.fold_in(key, 2)))
        if "mjx" in parts and physics is not None:
            out["mjx"] = physics.inputs(vs.env)
        return out

    return make


def time_mjx(fn, inputs, steps: int, reps: int, min_rep_s: float) -> dict:
    """Env-steps/s (``n * steps`` per call) of a compiled :meth:`MJXPhysics.loop` on ``(d, target)``."""
    d, target = inputs
    sec, times, inner = time_compiled(fn, [(d, target, jax.random.PRNGKey(1))], reps, min_rep_s)
    return dict(steps_per_s=target.shape[0] * steps / sec, times=times, inner=inner)


def warm(env):
    """One reset and one step of a Gymnasium vector env (its lazy jit compiles), as
    ``benchmark_vector_step`` does before it times: seconds."""
    t = time.perf_counter()
    env.action_space.seed(0)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    return time.perf_counter() - t


# -- driver ------------------------------------------------------------------------------------------
GYM_SERIES = ("vector_env", "gymnasium_functional")


def warm_env(name, task, n):
    """``(env, warm-up s)``: series ``name``'s vector env of ``n`` envs after :func:`warm`."""
    env = JaxvmVectorEnv(task, n) if name == "vector_env" else gymnasium_functional_env(task, n)
    return env, warm(env)


def run(task_name, task_kwargs, sizes, steps, reps, min_rep_s, duration, series, synchronized=False,
        reset_chunk=None, on_row=None, functional_max_envs=4096, compile_workers=0, budget_s=None):
    """One row of env-steps/s per num_envs in ``sizes``, in that order; ``on_row(rows, notes)`` after
    each series (partial results).

    The physics pair comes first: every size's ``loop`` and ``mjx`` are timed before any Gymnasium
    series. With ``compile_workers`` > 0 every size's programs (inputs, loop, mjx) are traced up front
    and compiled concurrently in that many threads (``*_compile_s`` then includes their contention),
    and the Gymnasium series' envs warm up (their lazy compiles) in up to 4 more threads while the
    physics pair is timed; with 0 each size is traced, compiled and timed in turn in this thread. No series
    starts after ``budget_s`` seconds (``notes["stopped_early"]`` names the first skipped).
    ``gymnasium_functional`` runs up to ``functional_max_envs`` envs: its autoreset compiles a reset
    for every distinct number of ended envs, which grows with the batch."""
    report = on_row or (lambda rows, notes: None)
    t0 = time.perf_counter()
    task = envs.make_functional(task_name, **task_kwargs)
    wrapper = AutoReset(task, reset_chunk=reset_chunk)
    physics = MJXPhysics(task) if "mjx" in series and task_name == "SpaceArm" else None
    pool = compile_pool(compile_workers)
    key = jax.random.PRNGKey(0)
    programs, rows, notes = {}, {n: dict(num_envs=n) for n in sizes}, dict(lower_s={})

    def submit_size(n):
        programs[("inputs", n)] = submit(pool, size_inputs(wrapper, n, series, synchronized, physics), key)
        shapes = programs[("inputs", n)][2]
        if "loop" in shapes:
            programs[("loop", n)] = submit(pool, scan_loop(wrapper, steps), shapes["loop"], key)
        if "mjx" in shapes:
            programs[("mjx", n)] = submit(pool, physics.loop(steps), *shapes["mjx"], key)
        notes["lower_s"][str(n)] = sum(v[1] for k, v in programs.items() if k[1] == n)

    def compiled(name, n):
        return programs.pop((name, n))[0].result()

    def out_of_time(what):
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            notes.setdefault("stopped_early", f"time budget {budget_s:g} s reached before {what}")
            return True
        return False

    def emit():
        report([r for r in rows.values() if len(r) > 1], notes)

    gym_sizes = [(name, n) for n in sizes for name in GYM_SERIES
                 if name in series and (name == "vector_env" or n <= functional_max_envs)]
    warmed = {}
    if compile_workers > 0:
        for n in sizes:
            submit_size(n)
        print(f"traced and lowered {len(programs)} programs in {sum(notes['lower_s'].values()):.1f} s; "
              f"compiling in {compile_workers} threads", flush=True)
        warmer = concurrent.futures.ThreadPoolExecutor(max(1, min(len(gym_sizes), 4)))
        for name, n in gym_sizes:
            warmed[(name, n)] = warmer.submit(warm_env, name, task, n)
        warmer.shutdown(wait=False)
    for n in sizes:
        row = rows[n]
        if out_of_time(f"the physics pair at {n} envs"):
            break
        if compile_workers == 0:
            submit_size(n)
        make, row["inputs_compile_s"] = compiled("inputs", n)
        inputs = make(key)
        if "loop" in inputs:
            fn, row["loop_compile_s"] = compiled("loop", n)
            sec, row["loop_times"], _ = time_compiled(fn, [(inputs["loop"], jax.random.PRNGKey(1))], reps, min_rep_s)
            row["loop"] = n * steps / sec
            row["loop_ends_per_step"] = float(fn(inputs["loop"], jax.random.PRNGKey(1))[2]) / steps
            row["loop_wall_s"] = time.perf_counter() - t0
            emit()
        if "mjx" in inputs:
            fn, row["mjx_compile_s"] = compiled("mjx", n)
            m = time_mjx(fn, inputs["mjx"], steps, reps, min_rep_s)
            row.update(mjx=m["steps_per_s"], mjx_times=m["times"], mjx_wall_s=time.perf_counter() - t0)
            emit()
        del inputs
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
                       if not k.endswith("_times")), flush=True)
    if warmed and not out_of_time("the Gymnasium series"):
        concurrent.futures.wait(list(warmed.values()))  # no warm-up beside the Gymnasium series' timings
    for name, n in gym_sizes:
        if out_of_time(f"{name} at {n} envs"):
            break
        try:
            vec, rows[n][f"{name}_warmup_s"] = (warmed.pop((name, n)).result() if (name, n) in warmed
                                                 else warm_env(name, task, n))
            rows[n][name] = benchmark_vector_step(vec, target_duration=duration, seed=0)
        except Exception as e:  # noqa: BLE001  (a Gymnasium series that fails is reported, not fatal)
            notes.setdefault("errors", {})[f"{name}_{n}"] = repr(e)[:2000]
            print(f"{name} at {n} envs failed: {e!r}"[:2000], flush=True)
            continue
        rows[n][f"{name}_wall_s"] = time.perf_counter() - t0
        emit()
        print(f"num_envs={n} {name}={rows[n][name]:.4g}", flush=True)
    pool.shutdown(wait=False, cancel_futures=True)
    for f in warmed.values():  # the warm-ups a time budget left unused
        f.cancel()
    return [r for r in rows.values() if len(r) > 1], notes


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    rows = result["rows"]
    for key in ("loop", "vector_env", "gymnasium_functional", "mjx"):
        pts = sorted((r["num_envs"], r[key]) for r in rows if key in r)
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


def make_parser() -> argparse.ArgumentParser:
    """This benchmark's command line."""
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
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="num_envs in the order to run them (the most wanted first); overrides the log2 flags")
    ap.add_argument("--task-kwargs", type=json.loads, default={}, metavar="JSON",
                    help="task constructor arguments, merged over --quick's")
    ap.add_argument("--compile-workers", type=int, default=None,
                    help="compile threads, every size's programs at once (default 12 on a GPU, 0 on the CPU: "
                         "each size compiled in turn in the main thread)")
    ap.add_argument("--budget-s", type=float, default=None, help="start no series after this many seconds")
    ap.add_argument("--tag", default=None, help="file name (default envs_<task>_<platform>[_quick][_sync][_series])")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    return ap


def main(argv=None):
    ap = make_parser()
    args = ap.parse_args(argv)
    if args.sizes is not None and min(args.sizes) < 1:
        ap.error(f"--sizes must be >= 1, got {args.sizes}")
    if args.compile_workers is not None and args.compile_workers < 0:
        ap.error(f"--compile-workers must be >= 0, got {args.compile_workers}")
    max_log2 = args.max_log2 if args.max_log2 is not None else (4 if args.quick else 16)
    steps = args.steps or (10 if args.quick else 100)
    duration = args.duration or (1.0 if args.quick else 5.0)
    reps = 2 if args.quick else args.reps
    min_log2 = args.min_log2 if args.min_log2 is not None else (1 if args.quick else 0)
    sizes = args.sizes or [2**k for k in range(min_log2, max_log2 + 1, args.log2_step or (3 if args.quick else 1))]
    series = args.series.split(",")
    unknown = sorted(set(series) - {"loop", "mjx", *GYM_SERIES})
    if unknown:
        ap.error(f"--series: unknown {unknown}; known: loop, mjx, {', '.join(GYM_SERIES)}")
    dev = jax.devices()[0]
    workers = (args.compile_workers if args.compile_workers is not None
               else default_compile_workers(dev.platform == "gpu"))
    device = f"{dev.platform}:{getattr(dev, 'device_kind', '')}"
    print(f"task={args.task} device={device} sizes={sizes} steps={steps}", flush=True)
    t0 = time.time()
    task_kwargs = {**(QUICK_TASK_KWARGS if args.quick else {}), **args.task_kwargs}
    os.makedirs(args.out, exist_ok=True)
    subset = "" if args.series == ap.get_default("series") else "_" + args.series.replace(",", "_")
    tag = args.tag or (f"envs_{args.task}_{dev.platform}" + ("_quick" if args.quick else "")
                       + ("_sync" if args.synchronized else "") + subset)
    command = "python -m benchmarks.envs " + " ".join(sys.argv[1:] if argv is None else argv)
    events = Events()  # programs loaded from a persistent compilation cache (JAX_COMPILATION_CACHE_DIR)

    def write(rows, notes):  # after every series: a run cut off by a time limit keeps what it measured
        result = dict(task=args.task, task_kwargs=task_kwargs, device=device, host=platform.node(), command=command,
                      jax=jax.__version__, mujoco=_mujoco_version(), steps_per_call=steps, series=series,
                      synchronized=args.synchronized, reset_chunk=args.reset_chunk, compile_workers=workers,
                      cache_dir=getattr(jax.config, "jax_compilation_cache_dir", None), cache_hits=events.cache_hits,
                      load_average=os.getloadavg(), rows=rows, wall_s=time.time() - t0, **notes)
        with open(os.path.join(args.out, tag + ".json") + ".tmp", "w") as f:
            json.dump(result, f, indent=1)
        os.replace(os.path.join(args.out, tag + ".json") + ".tmp", os.path.join(args.out, tag + ".json"))
        return result

    rows, notes = run(args.task, task_kwargs, sizes, steps, reps, args.min_rep_s, duration, series,
                      args.synchronized, args.reset_chunk, on_row=write, functional_max_envs=args.functional_max_envs,
                      compile_workers=workers, budget_s=args.budget_s)
    result = write(rows, notes)
    plot(result, os.path.join(args.out, tag + ".png"))
    print(f"wrote {os.path.join(args.out, tag)}.json/.png in {result['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
