"""A law of one's own, in a file of its own: task-space PD consensus through
an adapted Jacobian. examples/my_law.toml runs it on the paper's Simulation 2
team with ``controller = "my_law.py:AdaptivePD"`` (docs/laws.md, "A law from a
file"); run ``python examples/my_law.py`` for a short simulation of it.

Each arm pulls its end effector towards its neighbours' and, with leader
access, the leader's, in position and in velocity, through the transpose of
its estimated Jacobian ``Ĵ_i = J(q_i; â_k,i)``, with joint damping::

    τ_i = −Ĵ_iᵀ (kp e_i + kv ė_i) − kd q̇_i,
    e_i = Σ_j a_ij (X_i − X_j) + b_i (X_i − X0),   ė_i: the same sum of Ẋ,

and adapts ``â_k,i`` so that ``Ĵ_i q̇_i = Y_k(q_i, q̇_i) â_k,i`` matches the
measured ``Ẋ_i`` (a gradient flow on the velocity error)::

    dâ_k,i/dt = −γ Y_kᵀ (Y_k â_k,i − Ẋ_i).

It estimates no dynamics and no leader velocity: the team follows the moving
leader with a lag that shrinks as ``kp`` grows.
"""

import dataclasses

from mrmjax import laws


@dataclasses.dataclass(frozen=True)
class AdaptivePD(laws.Law):
    name = "adaptive_pd"
    label = "adaptive PD consensus"
    gain_names = ("kp", "kv", "kd", "gamma")
    default_gains = {"gamma": 0.5}  # a scenario may leave it out
    messages = {"X": 0, "Xd": 1}  # X compared with the leader's X0, Ẋ with its Ẋ0
    reads = ("q", "qd", "X", "Xd")  # it measures task velocity
    initial = ("ahat_k",)  # from the scenario's [initial]
    records = ("ahat_k",)  # saved with every record

    def init(self, model, gains, given, inputs, shared):
        return {"ahat_k": given["ahat_k"]}

    def message_values(self, model, gains, inputs, state):
        return {"X": inputs.x, "Xd": inputs.xd}

    def rates(self, model, gains, inputs, state, shared):
        q, qd, ahat_k = inputs.q, inputs.qd, state["ahat_k"]
        pull = gains.kp * inputs.sums["X"] + gains.kv * inputs.sums["Xd"]
        tau = -laws.tmatvec(model.jacobian(q, ahat_k), pull) - gains.kd * qd
        yk = model.kinematic_regressor(q, qd)
        dak = -gains.gamma * laws.tmatvec(yk, laws.matvec(yk, ahat_k) - inputs.xd)
        return laws.Out(rates={"ahat_k": dak}, tau=tau)


if __name__ == "__main__":
    import argparse
    import pathlib

    import jax

    import mrmjax
    from mrmjax.quantity import tracking_error

    jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--save-every", type=float, default=0.01)
    args = ap.parse_args()
    sc = mrmjax.load_scenario(pathlib.Path(__file__).with_name("my_law.toml"),
                              overrides={"horizon": args.horizon, "save_every": args.save_every})
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, save_every=sc.save_every, integrator=sc.integrator)
    err = tracking_error(sol.ys)
    print(f"{sc.params.law.label}: gains {dict((k, float(v)) for k, v in sc.params.gains.items())}; "
          f"max_i |X_i - X0| = {err[0]:.3g} m at t = 0, {err[-1]:.3g} m at t = {sc.horizon:g} s")
