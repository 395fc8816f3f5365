# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: v1
kind: ConfigMap
metadata:
  name: latency-profile
  namespace: lasp
  labels:
    app.kubernetes.io/name: latency-profile
    app.kubernetes.io/part-of: lasp-stream
data:
  orin.json: |
    {
      "name": "orin",
      "description": "LASP on Jetson AGX Orin at 1.8 FPS (Table II of the LASP paper): median frame latency 1000 / 1.8 = 555.56 ms. LASP's own rate on Orin, no TensorRT: the paper's headline streaming setting, online close to 80 % of offline. Assumed, since the paper gives no spread in numbers: a lognormal of sigma 0.18 clipped to [0.7, 2.0] x the median. Replace it with `lasp profile record` on a real device.",
      "distribution": "lognormal",
      "fps": 1.8,
      "median_ms": 555.56,
      "sigma": 0.18,
      "min_ms": 388.9,
      "max_ms": 1111.1,
      "derived_from": {
        "fps": 1.8,
        "model": "LASP",
        "platform": "Jetson AGX Orin",
        "source": "LASP paper (arXiv 2504.19115), Table II",
        "assumed": "sigma, min_ms and max_ms"
      }
    }
