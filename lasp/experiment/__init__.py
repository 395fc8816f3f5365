"""`lasp bench` and `lasp experiment`: running the topology, and grids of such runs.

The five services live in lasp.services; this package runs them, from outside:

- `launcher`: one bench run, the compose topology as local processes, one report;
- `compose`: docker-compose.yml read and interpolated, the topology the launcher runs;
- `preflight` and `shm`: the values a run's services are handed, checked before any
  starts; the Zenoh shared-memory segments released once they are gone;
- `netns`: two test hosts on one machine (network namespaces and a veth pair);
- `processes` and `signals`: the run's processes, always stopped in order, also when
  the launcher itself is told to stop;
- `grid`: an experiment's grid file (its axes and their combinations, the points);
- `run`: every point as one full bench run, a failed point recorded and skipped;
- `dilation` and `dilation_plan`: each point's playback rate, chosen from the host's compute;
- `report` and `plots`: the experiment's table, experiment.md and the figures;
- `paper`, `provenance` and `publish`: the paper's tables beside ours, and docs/results.md
  rebuilt from the experiments that were run.

Methods are not a run axis: the compensators run side by side on the one detector
stream of a point (docs/architecture.md#1-what-the-system-measures-and-why), so a grid's
`methods` chooses which of them are started (the others are dropped from the topology,
lasp.experiment.compose.derive_compose, which frees CPU) and reported.
"""
