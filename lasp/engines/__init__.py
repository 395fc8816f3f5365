"""The same topology on other engines: Docker Swarm, Kubernetes, a second swarm node.

- `stack`: docker-compose.yml as a Swarm stack file, and the docker commands of `lasp swarm`;
- `kube`: docker-compose.yml as a kustomize tree for Kubernetes (`deploy/kubernetes/`);
- `netns_engine`: a second Docker engine in a network namespace, joined as an edge worker;
- `swarm_faults` and `fault_table`: faults injected into a running stack, and their table;
- `swarm_run`: `lasp swarm`'s runs end to end (deploy, wait, faults, the second node), so
  the command module only parses and prints.

They read the compose file with lasp.launch.compose, and import nothing of
lasp.experiment or lasp.results.
"""
