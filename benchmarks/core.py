"""Core throughput benchmark: jaxvm forward dynamics and RK4 steps against MJX, by batch size.

For a 6-joint arm on a free-floating SE(3) base (12 velocity coordinates, built deterministically
below), in float32 by default:

* forward dynamics: evaluations/s of ``jit(vmap(jaxvm.forward_dynamics))``;
* jaxvm RK4: env-steps/s of ``jit(vmap(scan K x jaxvm.step(..., integrator="rk4")))``;
* jaxvm batched RK4: env-steps/s of ``jit(jaxvm.rollout(...))`` of K steps on a batched State
  with ``impl="batched"`` (:func:`rk4_batched_fn`; the batch innermost, the CPU default for a
  batch), with its compile time and its error against MuJoCo C (``--batched``: on the CPU by default);
  on a CPU exposed as several host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``,
  set before the run) its states are sharded over all of them along the batch (``host_devices``
  in the JSON), the way JAX uses several cores, as MuJoCo C's rollout uses ``nthread`` of them;
* MJX RK4: env-steps/s of ``jit(vmap(scan K x mjx.step))`` on the same system exported with
  ``jaxvm.to_mjcf`` (no geoms, contacts disabled, ``opt.integrator = RK4``, ``impl="jax"``),
  with the same generalised forces as ``ctrl`` of the motors of :func:`actuated_mjcf` (body-fixed
  base wrench, as jaxvm's);
* MuJoCo C RK4: env-steps/s of MuJoCo's threaded ``mujoco.rollout`` (float64, ``--mujoco-threads``,
  default all cores) on the same MuJoCo model, the same states and ctrl, K steps a call;
  ``ratio_rk4_vs_mujoco_c`` is jaxvm RK4 over it in the same run.

Error columns: the first ``--ref-batch`` states of each timed jaxvm (and MJX) call are compared
with MuJoCo C's float64 rollout from the same states (:func:`state_errors`); the two agree to
~1e-13 in float64 (jaxvm RKMK4 and MuJoCo's RK4 are both 4th order), so in a float32 run the
error is that of float32 arithmetic.

Method: every function is lowered and compiled outside the timing (compile time is reported
separately), run twice to warm up, then timed ``--reps`` times with ``block_until_ready``; each
repetition runs enough calls to last ``--min-rep-s``; the median is reported. The forward-dynamics
inputs rotate over three independent input sets so that small batches are not timed from cache.
K is ``--steps`` (100) but shrinks at the largest batches so that a call stays near 2^24 steps.
``--baseline`` also times the pre-optimisation forward dynamics (benchmarks/baseline_v0.py) at
the same batch sizes.

    python benchmarks/core.py --max-log2 12 --out benchmarks/results   # CPU
    python benchmarks/core.py --max-log2 20 --out $OUT                 # GPU

Writes ``core_<device>.json`` and ``core_<device>.png`` (log-log) into ``--out``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jaxvm  # noqa: E402


# -- the system ----------------------------------------------------------------------------------
def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    A = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * A + (1 - np.cos(angle)) * A @ A


def _box_inertia(mass, size, R):
    x, y, z = size
    d = mass * np.array([y * y + z * z, x * x + z * z, x * x + y * y]) / 12
    return R @ np.diag(d) @ R.T


def make_arm(dtype=jnp.float32) -> jaxvm.Model:
    """A UR5-like 6R arm (masses and lengths of that class) on a 60 kg vehicle with an SE(3) base.

    Every inertia tensor is a box's, rotated by a fixed tilt so that it is full (not diagonal),
    and every centre of mass is off the joint axes: nothing in the model is special-cased.
    Deterministic: the same numbers every run.
    """
    rng = np.random.default_rng(20240611)

    def tilt():
        return _rot(rng.normal(size=3), rng.uniform(0.1, 0.4))

    # name, parent, axis, pos in parent, mass, box size, com
    spec = [
        ("shoulder", None, (0, 0, 1), (0.3, 0.0, -0.25), 3.7, (0.12, 0.12, 0.15), (0.0, 0.0, 0.05)),
        ("upper_arm", "shoulder", (0, 1, 0), (0.0, 0.136, 0.089), 8.4, (0.10, 0.10, 0.45), (0.0, 0.0, 0.21)),
        ("forearm", "upper_arm", (0, 1, 0), (0.0, -0.12, 0.425), 2.3, (0.08, 0.08, 0.40), (0.0, 0.0, 0.19)),
        ("wrist1", "forearm", (0, 1, 0), (0.0, 0.0, 0.392), 1.2, (0.07, 0.07, 0.09), (0.0, 0.09, 0.0)),
        ("wrist2", "wrist1", (0, 0, 1), (0.0, 0.093, 0.0), 1.2, (0.07, 0.07, 0.09), (0.0, 0.0, 0.09)),
        ("wrist3", "wrist2", (0, 1, 0), (0.0, 0.0, 0.095), 0.19, (0.06, 0.06, 0.03), (0.0, 0.06, 0.0)),
    ]
    links = []
    for name, parent, axis, pos, mass, size, com in spec:
        links.append(jaxvm.Link(
            name=name, parent=parent, joint="revolute", axis=axis, pos=pos,
            rot=_rot(rng.normal(size=3), 0.05), mass=mass, inertia=_box_inertia(mass, size, tilt()),
            com=np.asarray(com) + 0.01 * rng.normal(size=3), anchor=(0.0, 0.0, 0.0)))
    base = jaxvm.BaseBody("vehicle", 60.0, _box_inertia(60.0, (1.2, 0.8, 0.5), tilt()),
                          com=(0.02, -0.01, 0.05))
    sites = [jaxvm.Site("tool", "wrist3", pos=(0.0, 0.08, 0.0))]
    return jaxvm.build_model("SE3", links, base_body=base, sites=sites, dtype=dtype)


def make_inputs(model, batch, seed, dtype):
    """A batch of random states (random attitude, joints, velocities) and generalised forces."""
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(batch, 4))
    R = jaxvm.lie.quat_to_rot(jnp.asarray(quat / np.linalg.norm(quat, axis=1, keepdims=True), dtype))
    state = jaxvm.State(R=jnp.asarray(R, dtype), p=jnp.asarray(rng.normal(size=(batch, 3)), dtype),
                        q=jnp.asarray(rng.uniform(-np.pi, np.pi, size=(batch, model.n)), dtype),
                        v=jnp.asarray(0.5 * rng.normal(size=(batch, model.nv)), dtype))
    # forces of the size of the inertia: accelerations of order 1 (a 0.2 kg wrist does not spin up)
    scale = np.sqrt(np.diag(np.asarray(jaxvm.mass_matrix(model, jnp.zeros(model.n, dtype), impl="dense"))))
    tau = jnp.asarray(scale**2 * rng.normal(size=(batch, model.nv)), dtype)
    return state, tau


# -- timing --------------------------------------------------------------------------------------
def _block(x):
    return jax.block_until_ready(x)


def time_compiled(fn, arg_sets, reps, min_rep_s):
    """Median seconds per call of a compiled fn, cycling over arg_sets; and the raw repetitions."""
    for args in arg_sets[:2]:
        _block(fn(*args))  # warm-up (first execution, allocations)
    t = time.perf_counter()
    _block(fn(*arg_sets[0]))
    one = max(time.perf_counter() - t, 1e-7)
    inner = max(1, int(min_rep_s / one))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        out = None
        for i in range(inner):
            out = fn(*arg_sets[i % len(arg_sets)])
        _block(out)
        times.append((time.perf_counter() - t) / inner)
    return statistics.median(times), times, inner


def compile_fn(f, *args):
    return compile_timed(jax.jit(f).lower(*args))


def compile_timed(lowered):
    """Compile a lowered program: (executable, seconds). XLA releases the GIL while it compiles, so
    the benchmarks hand these to a thread pool (the device machine has 16 cores)."""
    t = time.perf_counter()
    compiled = lowered.compile()
    return compiled, time.perf_counter() - t


class _CompileNow:
    """The :func:`compile_pool` of no threads: ``submit`` runs the call at once in this thread."""

    def submit(self, fn, *args):
        f = concurrent.futures.Future()
        f.set_result(fn(*args))
        return f

    def shutdown(self, **_):
        pass


def compile_pool(workers: int):
    """An executor for :func:`compile_timed` calls: ``workers`` threads, or (0) none, each call run at
    once where it is submitted (two concurrent XLA CPU compiles hung once on a 2-vCPU machine)."""
    if workers < 0:
        raise ValueError(f"compile workers must be >= 0, got {workers}")
    return concurrent.futures.ThreadPoolExecutor(workers) if workers > 0 else _CompileNow()


def default_compile_workers(gpu: bool) -> int:
    """Compile threads of the benchmarks: 12 on a GPU machine (16 cores), none on the CPU."""
    return 12 if gpu else 0


# -- the three workloads ---------------------------------------------------------------------------
def fd_fn(fd):
    return jax.vmap(fd, in_axes=(None, 0, 0))


def rk4_fn(steps, dt, impl="auto", stages="auto"):
    def rollout(model, state, tau):
        system = jaxvm.System.make(model, integrator="rk4", impl=impl, stages=stages)

        def body(s, _):
            return jaxvm.step(system, s, tau, dt), None

        return jax.lax.scan(body, state, None, length=steps)[0]

    return jax.vmap(rollout, in_axes=(None, 0, 0))


def rk4_batched_fn(steps, dt, stages="auto"):
    """K RKMK4 steps of a batch by ``jaxvm.rollout`` on a batched State (``impl="batched"``, the
    batch the innermost axis of every array; the final states)."""
    def rollout(model, state, tau):
        system = jaxvm.System.make(model, integrator="rk4", impl="batched", stages=stages)
        taus = jnp.broadcast_to(tau[:, None], (tau.shape[0], steps, tau.shape[1]))
        return jaxvm.rollout(system, state, taus, dt)[0]

    return rollout


def actuated_mjcf(model) -> str:
    """``jaxvm.to_mjcf(model)`` (no geoms) with one motor per generalised force: six on a site at the
    base frame's origin (site transmission, gear a unit wrench in the site frame: a body-fixed base
    force and torque, as jaxvm's tau is collocated with the body twist, eq. 2.14) and one per joint.
    ``ctrl = tau`` then applies the same generalised forces as jaxvm at every RK4 stage (MuJoCo's
    ``qfrc_applied`` would hold the base force fixed in the world frame)."""
    xml = jaxvm.to_mjcf(model, geoms=False)
    free = '<freejoint name="base"/>'
    if free not in xml:
        raise ValueError("actuated_mjcf: the benchmark system needs an SE3 base (a free joint)")
    xml = xml.replace(free, free + '\n      <site name="base_origin" pos="0 0 0" size="0.01"/>', 1)
    motors = [f'    <motor site="base_origin" gear="{" ".join("1" if j == i else "0" for j in range(6))}"/>'
              for i in range(6)]
    motors += [f'    <motor joint="{model.body_names[k + 1]}_joint" gear="1"/>' for k in range(model.n)]
    return xml.replace("</mujoco>", "  <actuator>\n" + "\n".join(motors) + "\n  </actuator>\n</mujoco>")


def mujoco_model(model, dt):
    """The MuJoCo model of the benchmark system: :func:`actuated_mjcf`, RK4 at dt, no contacts."""
    import mujoco

    mj = mujoco.MjModel.from_xml_string(actuated_mjcf(model))
    mj.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    mj.opt.timestep = dt
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return mj


def mjx_setup(model, dt):
    from mujoco import mjx

    mj = mujoco_model(model, dt)
    return mj, mjx.put_model(mj, impl="jax")


def to_mujoco(state):
    """(qpos, qvel) of a batch of jaxvm states in MuJoCo's free-joint convention (world linear, body
    angular velocity; the quaternion with w >= 0), as in :func:`jaxvm.mjcf.to_mujoco_state`."""
    quat = jax.vmap(jaxvm.lie.rot_to_quat)(state.R)
    quat = quat * jnp.sign(quat[:, :1] + (quat[:, :1] == 0))
    qpos = jnp.concatenate([state.p, quat, state.q], -1)
    qvel = jnp.concatenate([jnp.einsum("bij,bj->bi", state.R, state.v[:, :3]), state.v[:, 3:]], -1)
    return qpos, qvel


def mjx_data(mj, mx, model, state, tau):
    """Batched MJX Data holding the same states, the generalised forces as the motors' ctrl."""
    from mujoco import mjx

    d0 = mjx.make_data(mx, impl="jax")
    qpos, qvel = to_mujoco(state)

    def one(qp, qv, u):
        return d0.replace(qpos=qp, qvel=qv, ctrl=u)

    return jax.vmap(one)(qpos, qvel, tau)


def mjx_fn(steps):
    from mujoco import mjx

    def rollout(mx, d):
        def body(d, _):
            return mjx.step(mx, d), None

        return jax.lax.scan(body, d, None, length=steps)[0]

    return jax.vmap(rollout, in_axes=(None, 0))


class MujocoC:
    """MuJoCo C's threaded ``mujoco.rollout`` (a persistent pool of ``nthread`` threads, float64) on
    the :func:`mujoco_model` of the benchmark system: K steps of a batch under constant ctrl."""

    def __init__(self, model, dt, nthread):
        import mujoco
        from mujoco import rollout

        self.mujoco, self.mj, self.nthread = mujoco, mujoco_model(model, dt), nthread
        self.datas = [mujoco.MjData(self.mj) for _ in range(max(nthread, 1))]
        self.pool = rollout.Rollout(nthread=nthread)
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def inputs(self, state, tau, steps):
        """(models, initial_state, control, output buffer) for ``steps`` steps of a jaxvm batch."""
        mujoco, mj, d = self.mujoco, self.mj, self.datas[0]
        qpos, qvel = (np.asarray(x, np.float64) for x in to_mujoco(state))
        init = np.empty((qpos.shape[0], mujoco.mj_stateSize(mj, self.spec)))
        for b in range(qpos.shape[0]):
            d.qpos[:], d.qvel[:] = qpos[b], qvel[b]
            mujoco.mj_getState(mj, d, init[b], self.spec)
        ctrl = np.broadcast_to(np.asarray(tau, np.float64)[:, None], (qpos.shape[0], steps, mj.nu))
        ctrl = np.ascontiguousarray(ctrl)
        return [mj] * qpos.shape[0], init, ctrl, np.empty((qpos.shape[0], steps, init.shape[1]))

    def run(self, models, init, ctrl, out):
        """The rollout into ``out`` (shapes and types as :meth:`inputs` makes them: no checks)."""
        self.pool.rollout(models, self.datas, init, ctrl, skip_checks=True, nstep=ctrl.shape[1], state=out)
        return out

    def final(self, out):
        """(qpos, qvel) after the last step, from a full-physics state (time, qpos, qvel, ...)."""
        nq, nv = self.mj.nq, self.mj.nv
        qpos = out[:, -1, 1:1 + nq].copy()
        qpos[:, 3:7] *= np.sign(qpos[:, 3:4] + (qpos[:, 3:4] == 0))
        return qpos, out[:, -1, 1 + nq:1 + nq + nv].copy()

    def close(self):
        self.pool.close()


def state_errors(cand, ref):
    """Error of a batch of (qpos, qvel) against a reference: per state ``max_i |dqvel_i| /
    max(max_i |qvel_ref_i|, 1)`` and ``max_i |dqpos_i|``; their median and maximum over the batch."""
    (qp, qv), (rp, rv) = ((np.asarray(a, np.float64), np.asarray(b, np.float64)) for a, b in (cand, ref))
    scale = np.maximum(np.abs(rv).max(1), 1.0)
    ev = np.abs(qv - rv).max(1) / scale
    ep = np.abs(qp - rp).max(1)
    finite = np.isfinite(ev)
    return dict(qvel_rel_median=float(np.median(ev[finite])), qvel_rel_max=float(ev[finite].max()),
                qvel_rel_p999=float(np.quantile(ev[finite], 0.999)), qpos_abs_median=float(np.median(ep[finite])),
                qpos_abs_max=float(ep[finite].max()), max_abs_qvel_ref=float(np.abs(rv).max()),
                nonfinite=int((~finite).sum()), worst_state=int(np.argmax(np.where(finite, ev, -1))))


def mjx_final(out_m):
    """(qpos, qvel) of an MJX batch (quaternion with w >= 0)."""
    qpos = np.array(out_m.qpos, np.float64)
    qpos[:, 3:7] *= np.sign(qpos[:, 3:4] + (qpos[:, 3:4] == 0))
    return qpos, np.array(out_m.qvel, np.float64)


# -- driver -----------------------------------------------------------------------------------------
def device_slug(s):
    """A device name as a file-name part (shared by the benchmarks)."""
    return "".join(c if c.isalnum() else "_" for c in s).strip("_").lower()


def result_file(benchmark, out, tag=None):
    """``(path, result)`` of a benchmark's JSON: ``<out>/<benchmark>_<tag>.json`` (tag: "cpu" or the
    device name) and the record's header (device, platform, versions, host)."""
    dev = jax.devices()[0]
    tag = tag or ("cpu" if dev.platform == "cpu" else device_slug(dev.device_kind))
    os.makedirs(out, exist_ok=True)
    return os.path.join(out, f"{benchmark}_{tag}.json"), dict(
        benchmark=benchmark, device=dev.device_kind, platform=dev.platform, jax_version=jax.__version__,
        python=platform.python_version(), host_cpus=os.cpu_count())


def run_json_child(cmd, timeout_s):
    """Run a benchmark's child process under a deadline: the JSON object on its last output line, or
    ``{"error": ...}`` (deadline passed, or the child failed: its stderr's end)."""
    import subprocess

    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=True)
    except subprocess.TimeoutExpired:
        return dict(error=f"not done within the {timeout_s} s deadline")
    except subprocess.CalledProcessError as e:
        return dict(error=e.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    B = [r["batch"] for r in rows]
    fig, ax = plt.subplots(figsize=(7.5, 5))

    def series(key, label, style):
        pts = [(r["batch"], r[key]) for r in rows if r.get(key)]
        if pts:
            ax.plot(*zip(*pts, strict=True), style, label=label)

    series("fd_evals_per_s", "jaxvm forward dynamics (evals/s)", "o-")
    series("baseline_fd_evals_per_s", "jaxvm FD before optimisation (evals/s)", "o:")
    series("rk4_steps_per_s", "jaxvm RK4, jit(vmap(scan(step))) (env-steps/s)", "s-")
    series("rk4_batched_steps_per_s", "jaxvm RK4, batched rollout (env-steps/s)", "s--")
    series("mujoco_c_steps_per_s", "MuJoCo C mujoco.rollout, threaded, float64 (env-steps/s)", "v-")
    series("mjx_steps_per_s", "MJX RK4 (env-steps/s)", "^-")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(B)
    ax.set_xlabel("batch size")
    ax.set_ylabel("per second")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(f"{result['system']['name']}, {result['dtype']}, {result['device']} "
                 f"(jax {result['jax_version']})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-log2", type=int, default=None,
                    help="largest batch is 2**max_log2 (default 20 on GPU, 12 on CPU)")
    ap.add_argument("--min-log2", type=int, default=0)
    ap.add_argument("--log2-step", type=int, default=2, help="batch sizes 2**k for k = min, min + step, ...")
    ap.add_argument("--steps", type=int, default=100, help="K: RK4 steps per scanned call")
    ap.add_argument("--max-steps-per-call", type=int, default=2**24,
                    help="K shrinks (to at least 10) so that batch * K stays under this")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--min-rep-s", type=float, default=0.05)
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--stages", default="auto", choices=["auto", "scan", "inline"],
                    help="the System option of the jaxvm RK4 series (how the RK4 stages are traced)")
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--batched", default="auto", choices=["auto", "on", "off"],
                    help="time the jaxvm batched RK4 series (auto: on the CPU, where it is the default path)")
    ap.add_argument("--no-mujoco-c", action="store_true", help="skip MuJoCo C's threaded mujoco.rollout")
    ap.add_argument("--mujoco-threads", type=int, default=None, help="mujoco.rollout threads (default: all cores)")
    ap.add_argument("--mujoco-c-max-log2", type=int, default=None,
                    help="largest batch timed on MuJoCo C (default: all on CPU, 16 on GPU)")
    ap.add_argument("--ref-batch", type=int, default=4096,
                    help="the error columns compare the first this many states of a batch with MuJoCo C (float64)")
    ap.add_argument("--baseline", action="store_true", help="also time benchmarks/baseline_v0.py")
    ap.add_argument("--baseline-max-log2", type=int, default=None)
    ap.add_argument("--mjx-max-log2", type=int, default=None)
    ap.add_argument("--compile-workers", type=int, default=None,
                    help="compile threads (default 12 on GPU, 0 = compile in the main thread on CPU: two "
                         "concurrent XLA CPU compiles hung once on a 2-vCPU machine)")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="stop before a new batch size once this much wall time has passed")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    ap.add_argument("--tag", default=None, help="file name suffix (default: the device name)")
    args = ap.parse_args(argv)

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(args.dtype)
    t_start = time.perf_counter()
    dev = jax.devices()[0]
    gpu = dev.platform == "gpu"
    max_log2 = args.max_log2 if args.max_log2 is not None else (20 if gpu else 12)
    batches = [2**k for k in range(args.min_log2, max_log2 + 1, args.log2_step)]
    model = make_arm(dtype)
    dt = args.dt

    result = dict(
        benchmark="core", device=dev.device_kind, platform=dev.platform,
        jax_version=jax.__version__, jaxlib_version=jax.lib.__version__ if hasattr(jax, "lib") else None,
        python=platform.python_version(), host_cpus=os.cpu_count(), load_average_at_start=os.getloadavg(),
        dtype=args.dtype, dt=dt,
        jaxvm_implementation=jaxvm.linalg.resolve_impl("auto"), stages=jaxvm.integrate.resolve_stages(args.stages),
        reps=args.reps, statistic="median", integrator="jaxvm rk4 (RKMK4) / MuJoCo mjINT_RK4",
        system=dict(name="6R arm on an SE3 base", base="SE3", n_joints=model.n, nv=model.nv,
                    bodies=model.n + 1),
        rows=[])
    try:
        import mujoco

        result["mujoco_version"] = mujoco.__version__
        from importlib.metadata import version

        result["mujoco_mjx_version"] = version("mujoco-mjx")
    except Exception as e:  # noqa: BLE001
        result["mujoco_version"] = f"unavailable: {e}"
        args.no_mjx = True

    tag = args.tag or device_slug(dev.device_kind)
    os.makedirs(args.out, exist_ok=True)
    json_path = os.path.join(args.out, f"core_{tag}.json")
    png_path = os.path.join(args.out, f"core_{tag}.png")

    if not args.no_mjx:
        mj, mx = mjx_setup(model, dt)
    mjc = None
    if not args.no_mujoco_c and not str(result["mujoco_version"]).startswith("unavailable"):
        mjc = MujocoC(model, dt, args.mujoco_threads or os.cpu_count())
        result["mujoco_c"] = dict(nthread=mjc.nthread, api="mujoco.rollout.Rollout(nthread).rollout",
                                  control="ctrl of the actuated_mjcf motors", dtype="float64")
    mjc_max = args.mujoco_c_max_log2 if args.mujoco_c_max_log2 is not None else (16 if gpu else max_log2)
    result["error_metric"] = ("max over the first --ref-batch states of max_i |dqvel_i| / max(max_i |qvel_ref_i|, 1) "
                              "after the call's K steps, against MuJoCo C's float64 RK4 from the same states")

    fd = fd_fn(jaxvm.forward_dynamics)
    fd_base = None
    if args.baseline:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        import baseline_v0

        fd_base = fd_fn(baseline_v0.forward_dynamics)
        # the same function: check the rewrite against the old code on a batch
        s, t = make_inputs(model, 64, 3, dtype)
        a, b = jax.jit(fd)(model, s, t), jax.jit(fd_base)(model, s, t)
        result["baseline_rel_diff"] = float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))

    def save():
        with open(json_path, "w") as f:
            json.dump(result, f, indent=1)

    # Pipeline: trace and lower each batch size's programs (main thread, from abstract inputs),
    # hand them to a thread pool to compile (XLA releases the GIL), and time batch sizes from the
    # largest down as their programs become ready, so the numbers that matter most come first
    # and a run cut short still leaves them. compile_s is each compile's own wall time, with
    # other compiles running beside it (and, for small batches, other timings too).
    def steps_for(B):
        return max(10, min(args.steps, args.max_steps_per_call // B))

    def abstract_inputs(B, sharding=None):
        def sds(shape, dtype):
            return jax.ShapeDtypeStruct(shape, dtype, sharding=sharding)
        state = jaxvm.State(R=sds((B, 3, 3), dtype), p=sds((B, 3), dtype), q=sds((B, model.n), dtype),
                            v=sds((B, model.nv), dtype))
        return state, sds((B, model.nv), dtype)

    # the batched series on every host device (the CPU's cores as devices), the batch sharded over them
    host_sharding = None
    if not gpu and jax.device_count() > 1:
        mesh = jax.sharding.Mesh(np.asarray(jax.devices()), ("batch",))
        host_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    result["host_devices"] = 1 if host_sharding is None else jax.device_count()
    result["xla_flags"] = os.environ.get("XLA_FLAGS", "")  # e.g. the CPU's emitters (docs/measurements/benchmarks.md)

    order = sorted(batches, reverse=True)
    workers = args.compile_workers if args.compile_workers is not None else default_compile_workers(gpu)
    pool = compile_pool(workers)
    futures = {}
    lower_s = 0.0
    for B in order:
        t0 = time.perf_counter()
        s, t = abstract_inputs(B)
        jobs = {"fd": (fd, (model, s, t)), "rk4": (rk4_fn(steps_for(B), dt, stages=args.stages), (model, s, t))}
        if args.batched == "on" or (args.batched == "auto" and not gpu):
            jobs["rk4b"] = (rk4_batched_fn(steps_for(B), dt, stages=args.stages),
                            (model, *abstract_inputs(B, host_sharding)) if host_sharding is not None else (model, s, t))
        if fd_base is not None and (args.baseline_max_log2 is None or B <= 2**args.baseline_max_log2):
            jobs["fd0"] = (fd_base, (model, s, t))
        if not args.no_mjx and (args.mjx_max_log2 is None or B <= 2**args.mjx_max_log2):
            d = jax.eval_shape(lambda s, t: mjx_data(mj, mx, model, s, t), s, t)
            jobs["mjx"] = (mjx_fn(steps_for(B)), (mx, d))
        for name, (f, a) in jobs.items():
            try:
                lowered = jax.jit(f).lower(*a)
            except Exception as e:  # noqa: BLE001
                if name in ("fd", "rk4"):
                    raise
                result.setdefault("errors", {})[f"{name}_{B}"] = repr(e)[:2000]
                print("lowering failed:", name, B, repr(e)[:2000], flush=True)
                continue
            futures[(name, B)] = pool.submit(compile_timed, lowered)
        lower_s += time.perf_counter() - t0
    result["lower_s_total"] = lower_s
    result["compile_note"] = (f"compiled up to {workers} at a time in threads while later batch sizes were "
                              "traced and earlier ones timed: compile_s includes that contention" if workers
                              else "compiled one at a time in the main thread")
    print(f"traced and lowered {len(futures)} programs in {lower_s:.1f} s", flush=True)
    compiled, compile_s = {}, {}

    def ready(B):
        for key in [k for k in futures if k[1] == B]:
            try:
                compiled[key], compile_s[key] = futures.pop(key).result()
            except Exception as e:  # noqa: BLE001  (a variant that fails to compile is reported, not fatal)
                if key[0] in ("fd", "rk4"):
                    raise
                result.setdefault("errors", {})[f"{key[0]}_{key[1]}"] = repr(e)[:2000]
                print("compile failed:", key, repr(e)[:2000], flush=True)

    hdr = (f"{'batch':>8} {'K':>4} {'FD evals/s':>11} {'RK4 st/s':>11} {'err':>8} {'batched':>11} {'err':>8} "
           f"{'xC':>6} {'MuJoCo C':>11} {'xC':>6} "
           f"{'MJX st/s':>11} {'xMJX':>7} {'err':>8} {'FD0 ev/s':>10} "
           "| compile s: FD RK4 batched MJX")
    print(hdr, flush=True)
    for B in order:
        if args.budget_s and time.perf_counter() - t_start > args.budget_s:
            result["stopped_early"] = f"time budget {args.budget_s} s reached before batch {B}"
            break
        ready(B)
        K = steps_for(B)
        row = dict(batch=B, steps_per_call=K)
        sets = [make_inputs(model, B, 100 + i, dtype) for i in range(3)]
        c = compiled.pop(("fd", B))
        row["fd_compile_s"] = compile_s[("fd", B)]
        t, raw, inner = time_compiled(c, [(model, *s) for s in sets], args.reps, args.min_rep_s)
        row.update(fd_s_per_call=t, fd_evals_per_s=B / t, fd_reps_s=raw, fd_calls_per_rep=inner)
        row["fd_finite"] = bool(jnp.all(jnp.isfinite(c(model, *sets[0]))))
        if ("fd0", B) in compiled:
            c = compiled.pop(("fd0", B))
            row["baseline_fd_compile_s"] = compile_s[("fd0", B)]
            t, _, _ = time_compiled(c, [(model, *s) for s in sets], args.reps, args.min_rep_s)
            row.update(baseline_fd_evals_per_s=B / t)
        c = compiled.pop(("rk4", B))
        row["rk4_compile_s"] = compile_s[("rk4", B)]
        t, raw, _ = time_compiled(c, [(model, *sets[0])], args.reps, args.min_rep_s)
        row.update(rk4_s_per_call=t, rk4_steps_per_s=B * K / t, rk4_reps_s=raw)
        out_j = c(model, *sets[0])
        row["rk4_finite"] = bool(jnp.all(jnp.isfinite(out_j.v)))
        ref = None
        if mjc is not None:
            nref = min(B, args.ref_batch)
            if B <= 2**mjc_max:
                mjc_args = mjc.inputs(*sets[0], K)
                t, raw, _ = time_compiled(mjc.run, [mjc_args], args.reps, args.min_rep_s)
                row.update(mujoco_c_s_per_call=t, mujoco_c_steps_per_s=B * K / t, mujoco_c_reps_s=raw,
                           ratio_rk4_vs_mujoco_c=row["rk4_steps_per_s"] * t / (B * K))
                qp, qv = mjc.final(mjc_args[-1])
                ref = qp[:nref], qv[:nref]
                del mjc_args
            else:  # the reference alone, on the first nref states
                head = jax.tree_util.tree_map(lambda x, n=nref: x[:n], sets[0])
                ref = mjc.final(mjc.run(*mjc.inputs(*head, K)))
            row["rk4_vs_mujoco_c"] = state_errors([x[:nref] for x in to_mujoco(out_j)], ref)
        if ("rk4b", B) in compiled:
            c = compiled.pop(("rk4b", B))
            row["rk4_batched_compile_s"] = compile_s[("rk4b", B)]
            placed = sets[0] if host_sharding is None else jax.device_put(sets[0], host_sharding)
            t, raw, _ = time_compiled(c, [(model, *placed)], args.reps, args.min_rep_s)
            row.update(rk4_batched_s_per_call=t, rk4_batched_steps_per_s=B * K / t, rk4_batched_reps_s=raw)
            out_b = c(model, *placed)
            row["rk4_batched_finite"] = bool(jnp.all(jnp.isfinite(out_b.v)))
            if "mujoco_c_s_per_call" in row:
                row["ratio_rk4_batched_vs_mujoco_c"] = row["mujoco_c_s_per_call"] / t
            if ref is not None:
                row["rk4_batched_vs_mujoco_c"] = state_errors([x[:len(ref[0])] for x in to_mujoco(out_b)], ref)
            row["ratio_rk4_batched_vs_rk4"] = row["rk4_batched_steps_per_s"] / row["rk4_steps_per_s"]
            del out_b
        if ("mjx", B) in compiled:
            c = compiled.pop(("mjx", B))
            row["mjx_compile_s"] = compile_s[("mjx", B)]
            d = mjx_data(mj, mx, model, *sets[0])
            t, raw, _ = time_compiled(c, [(mx, d)], args.reps, args.min_rep_s)
            row.update(mjx_s_per_call=t, mjx_steps_per_s=B * K / t, mjx_reps_s=raw)
            out_m = mjx_final(c(mx, d))
            row["mjx_finite"] = bool(np.all(np.isfinite(out_m[1])))
            row["rk4_vs_mjx"] = state_errors(to_mujoco(out_j), out_m)
            if ref is not None:
                row["mjx_vs_mujoco_c"] = state_errors([x[:len(ref[0])] for x in out_m], ref)
            row["ratio_rk4_vs_mjx"] = row["rk4_steps_per_s"] / row["mjx_steps_per_s"]
            del d, out_m
        del sets, c, out_j
        result["rows"].append(row)
        save()
        plot(result, png_path)
        nan = float("nan")
        print(f"{B:>8} {K:>4} {row['fd_evals_per_s']:>11.3e} {row['rk4_steps_per_s']:>11.3e} "
              f"{row.get('rk4_vs_mujoco_c', {}).get('qvel_rel_max', nan):>8.1e} "
              f"{row.get('rk4_batched_steps_per_s', nan):>11.3e} "
              f"{row.get('rk4_batched_vs_mujoco_c', {}).get('qvel_rel_max', nan):>8.1e} "
              f"{row.get('ratio_rk4_batched_vs_mujoco_c', nan):>6.2f} "
              f"{row.get('mujoco_c_steps_per_s', nan):>11.3e} {row.get('ratio_rk4_vs_mujoco_c', nan):>6.2f} "
              f"{row.get('mjx_steps_per_s', nan):>11.3e} {row.get('ratio_rk4_vs_mjx', nan):>7.2f} "
              f"{row.get('mjx_vs_mujoco_c', {}).get('qvel_rel_max', nan):>8.1e}"
              f" {row.get('baseline_fd_evals_per_s', nan):>10.3e} | {row['fd_compile_s']:.1f} "
              f"{row['rk4_compile_s']:.1f} {row.get('rk4_batched_compile_s', nan):.1f} "
              f"{row.get('mjx_compile_s', float('nan')):.1f}", flush=True)

    pool.shutdown(wait=False, cancel_futures=True)
    if mjc is not None:
        mjc.close()
    result["rows"].sort(key=lambda r: r["batch"])
    rows = result["rows"]
    best = dict(fd_evals_per_s=max(r["fd_evals_per_s"] for r in rows),
                rk4_steps_per_s=max(r["rk4_steps_per_s"] for r in rows))
    if any("mjx_steps_per_s" in r for r in rows):
        best["mjx_steps_per_s"] = max(r.get("mjx_steps_per_s", 0) for r in rows)
        best["ratio_best_rk4_vs_best_mjx"] = best["rk4_steps_per_s"] / best["mjx_steps_per_s"]
    if any("mujoco_c_steps_per_s" in r for r in rows):
        best["mujoco_c_steps_per_s"] = max(r.get("mujoco_c_steps_per_s", 0) for r in rows)
        best["ratio_best_rk4_vs_best_mujoco_c"] = best["rk4_steps_per_s"] / best["mujoco_c_steps_per_s"]
    if any("rk4_batched_steps_per_s" in r for r in rows):
        best["rk4_batched_steps_per_s"] = max(r.get("rk4_batched_steps_per_s", 0) for r in rows)
    if any("baseline_fd_evals_per_s" in r for r in rows):
        best["baseline_fd_evals_per_s"] = max(r.get("baseline_fd_evals_per_s", 0) for r in rows)
    result["best"] = best
    result["wall_s"] = time.perf_counter() - t_start
    save()
    plot(result, png_path)
    print("best:", json.dumps(best), flush=True)
    print("wrote", json_path, png_path)
    return result


if __name__ == "__main__":
    main()
