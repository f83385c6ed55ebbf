"""The solvers and the driver: RK4 with a step schedule, Dormand-Prince that
follows the stiffness and locates the law's switches, the sampled-data
controller, checkpointing plans, and the rollout that drives them over one
field (:mod:`mrmjax.solvers._field` picks it). The public names are
re-exported by :mod:`mrmjax`."""
