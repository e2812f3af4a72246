"""Reorient a free-floating spacecraft with its arm alone: gradient-based planning through jaxvm.

The base is unactuated (tau_V = 0) and starts at rest, so the total momentum stays zero; the base
can still turn through the arm's motion (the geometric phase that the vehicle-arm coupling makes
possible). We differentiate a 100-step RKMK4 rollout with ``jax.grad`` and optimise smooth joint
torque profiles with Adam, for a batch of random initial guesses at once (``vmap``), then keep the
best. Run: ``python -m training.reorient`` (prints the result, saves ``reorient.png``).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxvm

HORIZON_S = 4.0
STEPS = 100
N_BASIS = 6  # sine basis functions per joint: zero torque at both ends


def satellite_with_arm() -> jaxvm.Model:
    """A 100 kg cube satellite with a 3-joint arm (about 15 kg), in zero gravity."""
    box = lambda m, a, b, c: np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) * m / 12
    links = [
        jaxvm.Link("shoulder", None, "revolute", axis=(0, 0, 1), pos=(0.5, 0, 0), mass=4.0,
                   com=(0.25, 0, 0), inertia=box(4.0, 0.5, 0.08, 0.08)),
        jaxvm.Link("upper_arm", "shoulder", "revolute", axis=(0, 1, 0), pos=(0.5, 0, 0), mass=6.0,
                   com=(0.4, 0, 0), inertia=box(6.0, 0.8, 0.1, 0.1)),
        jaxvm.Link("forearm", "upper_arm", "revolute", axis=(0, 1, 0), pos=(0.8, 0, 0), mass=5.0,
                   com=(0.35, 0, 0), inertia=box(5.0, 0.7, 0.1, 0.1)),
    ]
    base = jaxvm.BaseBody("satellite", 100.0, box(100.0, 1.0, 1.0, 1.0))
    sites = [jaxvm.Site("gripper", "forearm", pos=(0.7, 0, 0))]
    return jaxvm.build_model("SE3", links, base_body=base, sites=sites, gravity=(0, 0, 0))


def torque_profile(coeffs, t):
    """Joint torques at times t from sine coefficients (n_joints, N_BASIS)."""
    k = jnp.arange(1, N_BASIS + 1)
    basis = jnp.sin(jnp.pi * k[None, :] * t[:, None] / HORIZON_S)  # (T, N_BASIS)
    return basis @ coeffs.T


def make_loss(model, target_R):
    dt = HORIZON_S / STEPS
    t = jnp.arange(STEPS) * dt
    start = jaxvm.State.make(model)

    def simulate(coeffs):
        tau_q = torque_profile(coeffs, t)
        taus = jnp.concatenate([jnp.zeros((STEPS, model.m)), tau_q], -1)  # base unactuated
        return jaxvm.rollout(jaxvm.System.make(model), start, taus, dt)

    def loss(coeffs):
        final, _ = simulate(coeffs)
        attitude = jaxvm.lie.so3_log(target_R.T @ final.R)
        joints = jnp.sum(final.q**2) + jnp.sum(final.v[model.m:] ** 2)
        effort = 1e-4 * jnp.sum(coeffs**2)
        return 100.0 * jnp.sum(attitude**2) + joints + effort

    return loss, simulate


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--yaw-deg", type=float, default=15.0, help="target base rotation about z")
    parser.add_argument("--guesses", type=int, default=6, help="initial guesses optimised in parallel")
    parser.add_argument("--iters", type=int, default=250)
    parser.add_argument("--plot", default="reorient.png")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    model = satellite_with_arm()
    yaw = np.deg2rad(args.yaw_deg)
    target_R = jaxvm.lie.so3_exp(jnp.array([0.0, 0.0, yaw], jnp.float32))
    loss, simulate = make_loss(model, target_R)
    opt = optax.adam(0.3)

    @jax.jit
    def update(coeffs, opt_state):
        values, grads = jax.vmap(jax.value_and_grad(loss))(coeffs)
        updates, opt_state = opt.update(grads, opt_state)
        return optax.apply_updates(coeffs, updates), opt_state, values

    key = jax.random.PRNGKey(args.seed)
    coeffs = 2.0 * jax.random.normal(key, (args.guesses, model.n, N_BASIS))
    opt_state = opt.init(coeffs)
    t0 = time.perf_counter()
    for it in range(args.iters):
        coeffs, opt_state, values = update(coeffs, opt_state)
        if it % 50 == 0 or it == args.iters - 1:
            print(f"iter {it:4d}  best loss {float(values.min()):10.5f}  ({time.perf_counter() - t0:5.1f} s)")
    values = jax.vmap(loss)(coeffs)
    best = int(jnp.argmin(values))
    final, traj = simulate(coeffs[best])
    achieved = np.rad2deg(float(jaxvm.lie.so3_log(final.R)[2]))
    att_err = np.rad2deg(float(jnp.linalg.norm(jaxvm.lie.so3_log(target_R.T @ final.R))))
    h = jaxvm.spatial_momentum(model, final)
    print(f"target base yaw {args.yaw_deg:.2f} deg, achieved {achieved:.3f} deg "
          f"(attitude error {att_err:.3f} deg) using joint torques only")
    print(f"final joint angles {np.round(np.asarray(final.q), 4)} rad, |momentum| {float(jnp.linalg.norm(h)):.2e}")
    save_plot(model, coeffs[best], traj, args.plot)
    print(f"saved {args.plot}")
    return achieved, att_err


def save_plot(model, coeffs, traj, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = HORIZON_S / STEPS
    t = np.arange(1, STEPS + 1) * dt
    yaw = np.rad2deg(np.asarray(jax.vmap(jaxvm.lie.so3_log)(traj.R))[:, 2])
    tau = np.asarray(torque_profile(coeffs, jnp.asarray(t - dt)))
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(t, yaw)
    ax[0].set_ylabel("base yaw [deg]")
    ax[1].plot(t, np.asarray(traj.q))
    ax[1].set_ylabel("joint angle [rad]")
    ax[1].legend(model.body_names[1:], fontsize=8)
    ax[2].plot(t, tau)
    ax[2].set_ylabel("joint torque [N m]")
    ax[2].set_xlabel("time [s]")
    fig.suptitle("Free-floating reorientation with the arm (base unactuated)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
