"""The network (spec sections 1, 10 and 12): the graph and its sums over
neighbours, the leader, the component-major layout, and the pipeline that
evaluates any law on any robot (measurement, messages, sums, law, plant).
The public names are re-exported by :mod:`mrmjax`."""
