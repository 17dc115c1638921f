"""The Grafana dashboard (deploy/grafana/scenepolicy.json) asks only for what the service exports:
every metric its queries name, with every label they match or group by, is in a real scrape of
``/metrics`` from ``scenepolicy serve`` after a replay walked robots through it (real HTTP), and
every label value a query matches is one the service can send. The compose monitoring profile that
provisions it is checked in tests/test_deploy.py."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from avd_fixture import write_avd_folder
from scenepolicy.service.metrics import CLOSE_REASONS
from scenepolicy.service.node_step import STAGES
from scenepolicy.service.schemas import ERRORS

ROOT = Path(__file__).resolve().parents[1]
DASHBOARD = ROOT / "deploy" / "grafana" / "scenepolicy.json"
PROMETHEUS_LABELS = {"instance", "job"}  # added by the scrape (deploy/prometheus/prometheus.yml)
SELECTOR = re.compile(r"\b(scenepolicy_[a-z_]+)\b(\{[^}]*\})?")
MATCHER = re.compile(r'(\w+)\s*(=~|!~|!=|=)\s*"([^"]*)"')
GROUPING = re.compile(r"\b(?:by|without)\s*\(([^)]*)\)")
# the values each label can take, where the service fixes them
VALUES = {"code": set(ERRORS), "stage": set(STAGES), "reason": set(CLOSE_REASONS.values()),
          "decision": {"inherit", "recognize", "rotate", "abandoned"}}


def queries() -> list[tuple[str, str]]:
    d = json.loads(DASHBOARD.read_text())
    out = [(p["title"], t["expr"]) for p in d["panels"] for t in p.get("targets", [])]
    for v in d.get("templating", {}).get("list", []):
        q = v.get("query")
        if isinstance(q, dict):
            out.append((f"variable {v['name']}", q["query"]))
    return out


@pytest.fixture(scope="module")
def scrape(server, tmp_path_factory) -> dict[str, set[str]]:
    """Sample name -> the label names its series carry, from /metrics after a replay and an error."""
    home = write_avd_folder(tmp_path_factory.mktemp("dash_home"), n_points=9, rooms=("kitchen", "bedroom", "bathroom"),
                            image_size=24, seed=4)
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "replay", "--server", server.url, "--data", str(home),
                        "--paths", "3", "--robots", "2"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert httpx.get(server.url + "/v1/robots/nobody/map").status_code == 404  # an error answer: errors_total{code}
    text = httpx.get(server.url + "/metrics").text
    found: dict[str, set[str]] = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            found.setdefault(s.name, set()).update(s.labels)
    return found


def test_the_dashboard_covers_what_it_is_for():
    names = {m for _, e in queries() for m, _ in SELECTOR.findall(e)}
    for wanted in ("scenepolicy_requests_total", "scenepolicy_errors_total", "scenepolicy_stage_seconds_bucket",
                   "scenepolicy_request_seconds_bucket", "scenepolicy_decisions_total", "scenepolicy_active_sessions",
                   "scenepolicy_store_data_lost_total", "scenepolicy_connections_closed_total"):
        assert wanted in names, wanted
    exprs = " ".join(e for _, e in queries())
    assert "histogram_quantile(0.99" in exprs and "histogram_quantile(0.5" in exprs
    assert re.search(r'code=~"[^"]*store_unavailable', exprs)


def test_every_queried_metric_and_label_is_exported(scrape):
    bad = []
    for title, expr in queries():
        selectors = SELECTOR.findall(expr)
        assert selectors, f"{title}: no scenepolicy metric in {expr}"
        metrics = set()
        for name, braces in selectors:
            if name not in scrape:
                bad.append(f"{title}: {name} is not exported")
                continue
            metrics.add(name)
            for label, op, value in MATCHER.findall(braces):
                if label in PROMETHEUS_LABELS:
                    continue
                if label not in scrape[name]:
                    bad.append(f"{title}: {name} has no label {label}")
                elif label in VALUES and op in ("=", "=~"):
                    options = value.split("|") if op == "=~" else [value]
                    unknown = [o for o in options if o not in VALUES[label]]
                    if unknown:
                        bad.append(f"{title}: {label} value(s) {unknown} never sent")
        labels = set().union(*(scrape[m] for m in metrics)) if metrics else set()
        for group in GROUPING.findall(expr):
            for label in (g.strip() for g in group.split(",") if g.strip()):
                if label not in labels | PROMETHEUS_LABELS:
                    bad.append(f"{title}: grouped by {label}, which {sorted(metrics)} do not carry")
        for metric, label in re.findall(r"label_values\((\w+),\s*(\w+)\)", expr):
            if label not in scrape.get(metric, set()) | PROMETHEUS_LABELS:
                bad.append(f"{title}: label_values of {metric} by {label}")
    assert not bad, "\n".join(bad)


def test_a_misspelt_query_would_be_caught(scrape):
    """The check itself: a metric or label the service does not export is found."""
    assert "scenepolicy_request_total" not in scrape and "scenepolicy_requests_total" in scrape
    assert "route" in scrape["scenepolicy_requests_total"] and "stage" not in scrape["scenepolicy_requests_total"]
    assert {"le", "stage"} <= scrape["scenepolicy_stage_seconds_bucket"]


def test_the_dashboard_reads_one_datasource_variable():
    d = json.loads(DASHBOARD.read_text())
    assert d["uid"] == "scenepolicy-service"
    names = [v["name"] for v in d["templating"]["list"]]
    assert names == ["datasource", "instance"]
    for p in d["panels"]:
        assert p["datasource"]["uid"] == "${datasource}" and p["targets"], p["title"]
    ids = [p["id"] for p in d["panels"]]
    assert len(ids) == len(set(ids))
