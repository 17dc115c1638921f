"""Label nodes with the SDK the way its README shows, sync and async, with typed callbacks, a
deadline, a retry hook and the typed errors.

    python clients/python/examples/label_nodes.py http://127.0.0.1:8000 view.jpg

The tests check this file with ``mypy --strict`` (every call typed, none ``Any``) and run it
against a live server (tests/test_client_typing.py).
"""

from __future__ import annotations

import asyncio
import logging
import sys
from pathlib import Path

from scenepolicy_client import (REP103, AsyncClient, Client, DeadlineExceeded, Inherit, Labelled, NodeMap,
                                NodeResult, Ready, Recognized, RetryEvent, RetryPolicy, RotateRequest,
                                ScenePolicyError, SessionLimit, ViewPending)


class Robot:
    """Stands in for a camera and a base: ``capture`` returns the JPEG it sees, ``rotate``
    turns it in place (here it only counts)."""

    def __init__(self, image: Path) -> None:
        self.image = image
        self.heading = 0.0

    def capture(self) -> bytes:
        return self.image.read_bytes()

    def rotate(self, deg: float) -> None:  # -60, -30, +30 or +60 (an int) in the service convention
        self.heading += deg

    async def capture_async(self) -> bytes:
        await asyncio.sleep(0)
        return self.capture()


def log_retry(event: RetryEvent) -> None:
    attempt: int = event.attempt
    wait: float = event.wait_s
    status: int | None = event.status
    print(f"retry {attempt} of {event.method} {event.path} in {wait:.2f} s: {event.reason} {status}")


def label_one(client: Client, robot: Robot, robot_id: str) -> Labelled:
    node = client.label_node(robot_id, robot.capture, robot.rotate, pose=(1.5, -0.4, 90.0), new_path=True,
                             turn_back=True, deadline=5.0)
    label: str = node.label
    score: float = node.score
    decision: str = node.decision
    print(label, score, decision)
    return node


def by_hand(client: Client, robot_id: str, image: Path) -> tuple[str, float]:
    r: NodeResult = client.node(robot_id, image, node_id="n17", pose=(1.5, -0.4, 90))
    if isinstance(r, RotateRequest):
        angle: int = r.angle_deg
        print("turn by", angle)
        r = client.view(robot_id, r.node_id, image.read_bytes())
    if isinstance(r, Inherit):
        print("inherited", r.label)
    probs: dict[str, float] | None = r.probs
    total_ms: float = r.timings_ms.total
    print(type(r).__name__, r.label, r.score, probs, total_ms)
    assert r.label is not None and r.score is not None
    return r.label, r.score


def run(url: str, image: Path) -> None:
    robot = Robot(image)
    retry = RetryPolicy(retries=2, backoff=0.1)
    with Client(url, timeout=5.0, retry=retry, deadline=8.0, on_retry=log_retry) as client:
        ready: Ready = client.ready()
        labels: list[str] = client.labels()
        print("ready", ready.ready, labels)
        first = label_one(client, robot, "example-sync")
        assert isinstance(first, (Inherit, Recognized))
        by_hand(client, "example-sync", image)
        m: NodeMap = client.map("example-sync")
        pose = m.nodes[-1].pose
        if pose is not None:
            x, y, yaw = REP103.pose_from_service(pose)
            print("last pose (REP 103)", x, y, yaw)
        svg: str = client.map_svg("example-sync")
        print(len(m), "nodes,", len(svg), "bytes of SVG")
        try:
            client.node("example-sync", image, node_id="n18")
        except ViewPending as e:
            print("pending:", e.pending)
        except SessionLimit as e:
            wait: float | None = e.retry_after
            print("service full, retry after", wait)
        except DeadlineExceeded as e:
            elapsed: float = e.elapsed
            print("gave up after", elapsed, "s waiting on", e.waiting_on)
        except ScenePolicyError as e:
            code: str = e.code
            status: int | None = e.status
            print("error", code, status)
        ended = client.end("example-sync")
        nodes: int = ended.nodes
        print("ended", nodes)


async def run_async(url: str, image: Path) -> None:
    robot = Robot(image)
    async with AsyncClient(url, deadline=8.0, on_retry=log_retry) as client:
        node: Labelled = await client.label_node("example-async", robot.capture_async, robot.rotate, new_path=True)
        plain: Labelled = await client.label_node("example-async", robot.capture, robot.rotate)
        print(node.label, plain.label)
        m: NodeMap = await client.map("example-async")
        print(len(m.nodes), "nodes")
        await client.end("example-async")


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.WARNING)  # the SDK logs each retry on "scenepolicy_client" at WARNING
    url, image = argv[0], Path(argv[1])
    run(url, image)
    asyncio.run(run_async(url, image))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
