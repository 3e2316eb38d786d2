"""``GET /api/presets`` with many user presets against the 0.1 s target.

Saves ``--count`` user presets (``iiwa14_hold`` under as many names) in a
temporary folder, then lists them through the REST route (FastAPI's
``TestClient``, no port opened): first once cold (every file read and
validated), then ``--repeats`` times with nothing changed, and once more after
one file was rewritten. Prints the times and, as the last line,
``ratio=<median unchanged listing / 0.1 s>``. Target: ratio <= 1.

    python benchmarks/bench_presets.py [--count 500] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from fastapi.testclient import TestClient

from server.live.api import ApiConfig, create_app
from server.schema import load_preset
from server.schema.store import UserPresets

TARGET_S = 0.1


def _listing_s(client: TestClient, count: int) -> float:
    t0 = time.perf_counter()
    r = client.get("/api/presets")
    wall = time.perf_counter() - t0
    assert r.status_code == 200 and len(r.json()["user"]) == count, r.text[:300]
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    preset = load_preset("iiwa14_hold")
    with tempfile.TemporaryDirectory() as tmp:
        store = UserPresets(Path(tmp))
        t0 = time.perf_counter()
        for i in range(args.count):
            store.save(preset, f"user_{i:04d}")
        print(f"saved {args.count} user presets in {time.perf_counter() - t0:.2f} s")
        app = create_app(None, ApiConfig(store=store))
        with TestClient(app, base_url="http://127.0.0.1:8081") as client:
            cold = _listing_s(client, args.count)
            warm = statistics.median(_listing_s(client, args.count) for _ in range(args.repeats))
            store.save(preset.model_copy(update={"description": "changed"}), "user_0000", overwrite=True)
            changed = _listing_s(client, args.count)
    print(
        f"GET /api/presets, {args.count} user presets: first {cold:.3f} s, "
        f"unchanged {warm:.4f} s (median of {args.repeats}), one file changed {changed:.4f} s"
    )
    print(f"ratio={warm / TARGET_S:.3f}")


if __name__ == "__main__":
    main()
