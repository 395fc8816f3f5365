"""`lasp experiment`: grids of full bench runs, their tables and plots.

Each point of a grid is one `lasp bench` run (lasp.launch); this package chooses the
points and reads their reports:

- `grid`: an experiment's grid file (its axes and their combinations, the points);
- `run`: every point as one full bench run, a failed point recorded and skipped;
- `dilation` and `dilation_plan`: each point's playback rate, chosen from the host's compute;
- `report` and `plots`: the experiment's table, experiment.md and the figures;
- `paper`: the paper's tables beside ours (the `paper:` block of an experiment file).

docs/results.md is made from the records of these runs by lasp.results.publish.

Methods are not a run axis: the compensators run side by side on the one detector
stream of a point (docs/architecture.md#1-what-the-system-measures-and-why), so a grid's
`methods` chooses which of them are started (the others are dropped from the topology,
lasp.launch.compose.derive_compose, which frees CPU) and reported.
"""
