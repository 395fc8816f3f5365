"""`lasp bench`: one run of the compose topology as local processes on this host.

- `launcher`: one bench run, the compose topology as local processes, one report;
- `compose`: docker-compose.yml read and interpolated, the topology the launcher runs (its
  service helpers, `command_of`, `serves`, ..., are shared with the engines);
- `preflight` and `shm`: the values a run's services are handed, checked before any
  starts; the Zenoh shared-memory segments released once they are gone;
- `processes`, `signals` and `orphans`: the run's processes, always stopped in order, also
  when the launcher itself is told to stop or is killed;
- `netns`: two test hosts on one machine (network namespaces and a veth pair);
- `ports` and `provenance`: free local ports, and where a result came from.

It imports nothing of lasp.engines, lasp.experiment or lasp.results: those build on it.
"""
