"""`lasp bench` and `lasp experiment`: running the topology, and grids of such runs.

The five services live in lasp.services; this package runs them, from outside:

- `launcher`: one bench run, the compose topology as local processes, one report;
- `processes` and `signals`: the run's processes, always stopped in order, also when
  the launcher itself is told to stop;
- `grid`: an experiment's grid file (its axes and their combinations, the points);
- `run`: every point as one full bench run, a failed point recorded and skipped;
- `report` and `plots`: the experiment's table, experiment.md and the figures.

Methods are not a run axis: the compensators run side by side on the one detector
stream of a point (DESIGN section 2), so a grid's `methods` chooses which of them are
started (the others are dropped from the topology, lasp.experiment.compose.derive_compose,
which frees CPU) and reported.
"""
