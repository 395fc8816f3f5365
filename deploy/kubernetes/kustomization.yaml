# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: lasp
resources:
- namespace.yaml
- latency-profile.yaml
- volumes.yaml
- router.yaml
- inputs.yaml
- scorer.yaml
- detector.yaml
- compensator-zero-hold.yaml
- compensator-constant-velocity.yaml
- compensator-kalman-held.yaml
- compensator-kalman.yaml
- compensator-trajectory.yaml
- replayer.yaml
- prometheus.yaml
- grafana.yaml
secretGenerator:
- name: zenoh-auth
  files:
  - zenoh_users=secrets/zenoh_users.txt
  - zenoh_password=secrets/zenoh_password.txt
