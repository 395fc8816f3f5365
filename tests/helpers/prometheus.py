"""One instant query of a Prometheus server on this host (the container and swarm tests
check what it scraped); proxies are bypassed: the server is on loopback."""

from __future__ import annotations

import json
import time
import urllib.parse
import urllib.request


def prom_query(port: int, query: str) -> list[dict]:
    """The result vector of `query` at the server on 127.0.0.1:`port` (asserts success)."""
    url = f"http://127.0.0.1:{port}/api/v1/query?" + urllib.parse.urlencode({"query": query})
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(url, timeout=10) as resp:
        body = json.load(resp)
    assert body["status"] == "success", body
    return body["data"]["result"]


def wait_until_scraped(port: int, services: list[str], tries: int = 30) -> dict[str, float]:
    """`up` of each service (its target label) at the latest scrape over the last 15 min,
    retried for up to `tries` seconds: the last scrapes are at most one interval old."""
    seen: dict[str, float] = {}
    for _ in range(tries):
        seen = {r["metric"].get("service"): float(r["value"][1])
                for r in prom_query(port, 'max_over_time(up{job="lasp"}[15m])')}
        if all(seen.get(s) == 1.0 for s in services):
            break
        time.sleep(1.0)
    return {s: seen.get(s) for s in services}
