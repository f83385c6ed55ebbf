"""mrmjax: distributed task-space tracking for teams of manipulators with
uncertain kinematics and dynamics (Xu, Li, Chen 2016), in JAX.

The public surface::

    sc = mrmjax.load_scenario("sim2")
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, integrator=sc.integrator)
"""

# Importing mrmjax changes no JAX setting. float64, the default for
# reproduction, needs JAX's 64-bit mode: turn it on at the start of the program,
#     jax.config.update("jax_enable_x64", True)
# (or set JAX_ENABLE_X64=1); a float64 scenario is refused with that message
# otherwise. float32 scenarios: load_scenario(..., dtype=jnp.float32). The
# command line turns 64-bit mode on itself.

from mrmjax import robots  # noqa: E402
from mrmjax import laws  # noqa: E402
from mrmjax.laws.filtered import filtered_velocity_law, modified_reference_acceleration  # noqa: E402
from mrmjax.laws.measured import measured_velocity_law, reference_velocity  # noqa: E402
from mrmjax.network._graph import (  # noqa: E402
    Graph, GraphError, SwitchingGraph, complete, from_edges, h_matrix, is_symmetric, lambda_min_h,
    laplacian, make_graph, min_real_eig_h, paper_graph, path, random_connected, ring, star, unreached, validate)
from mrmjax.solvers._integrate import RK4, Adaptive, fusion_barrier, rk4_step, spectral_radius  # noqa: E402
from mrmjax.solvers._integrate import segments as rk4_segments  # noqa: E402
from mrmjax.solvers._checkpoint import SegmentPlan, peak_bytes as checkpoint_peak_bytes, plan_segments as checkpoint_plan  # noqa: E402
from mrmjax.network._leader import (  # noqa: E402
    Circle, Helix, LeaderError, LeaderFunction, Lissajous, Waypoints, leader_from_config, observer_bounds, paper_circle,
    waypoints)
from mrmjax._linalg import sr_inverse  # noqa: E402
from mrmjax.laws.observer import observer, sign  # noqa: E402
from mrmjax.network._minor import consensus_error  # noqa: E402
from mrmjax.solvers._rollout import Health, Solution, checkpoint_schedule, default_save, rollout, rollout_batch, simulate  # noqa: E402
from mrmjax.solvers._sampled import FILTER_UPDATES, SIGNALS as SENSOR_SIGNALS, Sampling, SamplingError, sampling  # noqa: E402
from mrmjax.solvers._sampled import grid as sample_grid  # noqa: E402
from mrmjax._scenario import (  # noqa: E402
    BUILTIN, EMBEDDED, SERIAL_MODELS, Scenario, ScenarioError, load_scenario, parse_scenario, read_config, serial_robot)
from mrmjax.solvers._field import evaluate, implementation, system_for, vector_field  # noqa: E402
from mrmjax.network._system import CONTROLLERS, Aux, Params, State, forward_dynamics, initial_state, measure  # noqa: E402
from mrmjax.laws import Gains, Law  # noqa: E402

#: Every gain of the registered laws, kept for compatibility: apps and user code
#: read a law's own, ``params.law.gain_names`` (``mrmjax.laws.resolve(name).gain_names``).
GAIN_NAMES = tuple(dict.fromkeys([g for name in CONTROLLERS for g in laws.resolve(name).gain_names]
                                 + [g for name in laws.OBSERVERS for g in laws.resolve(name).gain_names]))

__version__ = "0.1.0"
