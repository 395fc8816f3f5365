"""One instant query of a Prometheus server on this host (the container and swarm tests
check what it scraped); proxies are bypassed: the server is on loopback."""

from __future__ import annotations

import json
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
