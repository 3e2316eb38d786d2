"""Fuzz the REST API of a real ``petc serve``, then send it a table of hostile requests.

Starts one ``petc serve`` subprocess (rerun on, as users run it, so
``GET /api/run.rrd`` builds real recordings) on free loopback ports (page
on P, REST API on P + 1, a temporary user presets folder), waits for
``GET /api/health``, and runs two parts against it; nothing is mocked.

1. schemathesis (4.x, ``schemathesis run`` as a subprocess) on
   ``/openapi.json`` with every check (``--checks all``), every phase
   (examples, coverage, fuzzing, stateful), sized so that at least ``--cases``
   test cases run in total (``--max-examples`` per operation from the number
   of operations; a fuzzing-only top-up round if the first round falls short).
   The number of cases comes from schemathesis' own JSON report, the responses
   and checks from its NDJSON event log. It prints schemathesis' summary, the
   number of cases, every 5xx response (by status and operation) and every
   failing check by name with a count and one example. A 5xx fails the run;
   the other checks (status code, schema, Allow header, positive data, ...)
   are listed as "conformance": reported, not fatal.
   Then it restores a normal state over the API (speed 1, load
   ``iiwa14_paper``, resume) and checks the loop still advances at 1x:
   simulated time / wall time over 3 s within [0.7, 1.3].
2. hostile inputs (``HOSTILE``, one row per case): lone surrogates, NaN and
   Infinity, loose conversions, huge arrays, deep nesting, a foreign Origin or
   Host (also on the viser websocket and page), oversized and chunked bodies
   (with the server's RSS before and after), bad query parameters, OPTIONS and
   an unknown method, each expecting its status. Every 4xx from the API must
   carry ``{"detail": {"message": str, "problems": [str, ...]}}``, and a 422
   a non-empty ``problems`` (naming the field where the row says so). One line
   per case: PASS/FAIL, name, expected, got, time, response size, start of the
   body. Then the server must still be healthy and advance at 1x.

Duration: the hostile table takes about 10 s; schemathesis about 30 ms a
case (stateful cases ~55 ms, fuzzing ~20 ms), so the default 10,000 cases
take about 5 minutes. schemathesis reads ``benchmarks/schemathesis.toml``
(413, the documented answer to a body over the limit, counts as rejecting
negative data).

The exit status is 0 only if there was no 5xx, every hostile case passed,
the loop still ran at 1x after each part and the server's log holds no
traceback (an error the API did not show, in the simulation thread say). The temporary folder (server log,
schemathesis output and reports, user presets) is removed on success and kept
(its path printed) otherwise.

    python benchmarks/fuzz_api.py [--cases 10000] [--seed 0] [--workers 1] [--port P]
    python benchmarks/fuzz_api.py --hostile-only     # the quick part (~15 s)
    python benchmarks/fuzz_api.py --fuzz-only --cases 500
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import httpx
from served import ROOT, ServeProcess

from ui.app import free_port_block

EVIL = "http://evil.example"
RATE_RANGE = (0.7, 1.3)  # simulated / wall time after a part
SETTLE_S = 0.3  # for the loop to act on a request before the state is compared


# ---------------------------------------------------------------- the server


def fresh_client(server: ServeProcess) -> httpx.Client:
    """A client that opens a new connection per request: a connection the server
    dropped after one row (uvicorn closes it after a 500) does not fail the next."""
    return httpx.Client(base_url=server.api_url, timeout=30.0, limits=httpx.Limits(max_keepalive_connections=0))


def restore_and_check_rate(api: httpx.Client, server: ServeProcess, what: str) -> bool:
    """Speed 1, load iiwa14_paper, resume; then health 200 and simulated / wall time over 3 s in RATE_RANGE."""
    print(f"\n-- after {what}: restore (speed 1, load iiwa14_paper, resume) and check the loop runs at 1x")
    if not server.alive():
        print(f"FAIL: the server is gone (exit {server.proc.returncode})\n{server.tail()}")
        return False
    try:
        for method, path, body in (
            ("PUT", "/api/speed", {"speed": 1.0}),
            ("POST", "/api/load", {"name": "iiwa14_paper"}),
            ("POST", "/api/resume", None),
        ):
            r = api.request(method, path, json=body)
            print(f"  {method} {path} {json.dumps(body) if body else ''} -> {r.status_code}")
            if r.status_code != 200:
                print(f"FAIL: {r.text[:300]}")
                return False
        health = api.get("/api/health")
        print(f"  GET /api/health -> {health.status_code}")
        if health.status_code != 200:
            return False
        # The loaded preset is in force once the loop has built it (a reset the fuzz asked
        # for just before, a run of up to MAX_LIVE_SAMPLES, may take the loop tens of seconds).
        w = time.perf_counter()
        while (s := api.get("/api/state").json())["preset"] != "iiwa14_paper" or s["pending_reset"] or s["paused"]:
            if time.perf_counter() - w > 120:
                print(f"FAIL: iiwa14_paper not running 120 s after the load: {json.dumps(s)[:300]}")
                return False
            time.sleep(0.2)
        print(f"  iiwa14_paper in force after {time.perf_counter() - w:.1f} s")
        time.sleep(1.0)  # let the new run settle
        t0, w0 = api.get("/api/state").json()["t"], time.perf_counter()
        time.sleep(3.0)
        t1, w1 = api.get("/api/state").json()["t"], time.perf_counter()
    except (httpx.HTTPError, ValueError, KeyError) as e:
        print(f"FAIL: {type(e).__name__}: {e}\n{server.tail()}")
        return False
    rate = (t1 - t0) / (w1 - w0)
    ok = RATE_RANGE[0] <= rate <= RATE_RANGE[1]
    print(
        f"{'PASS' if ok else 'FAIL'}: the loop advanced {t1 - t0:.3f} s simulated in {w1 - w0:.3f} s wall: "
        f"{rate:.3f}x (must be in [{RATE_RANGE[0]}, {RATE_RANGE[1]}])"
    )
    return ok


# ------------------------------------------------------- part 1: schemathesis


def operations(api_url: str) -> tuple[int, int]:
    """(operations, operations with parameters or a body) in the OpenAPI document."""
    doc = httpx.get(f"{api_url}/openapi.json", timeout=10.0).json()
    methods = {"get", "put", "post", "delete", "options", "head", "patch", "trace"}
    ops = [op for item in doc["paths"].values() for m, op in item.items() if m in methods]
    return len(ops), sum(1 for op in ops if op.get("parameters") or op.get("requestBody"))


def schemathesis_cmd(url: str, max_examples: int, seed: int, phases: str, workers: int, report: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "schemathesis.cli",
        "--config-file",
        str(ROOT / "benchmarks" / "schemathesis.toml"),
        "run",
        url,
        "--checks",
        "all",
        "--phases",
        phases,
        "--max-examples",
        str(max_examples),
        "--seed",
        str(seed),
        "--workers",
        str(workers),
        "--continue-on-failure",  # keep generating after a failure: the case count is what we asked for
        "--suppress-health-check",
        "all",
        "--request-timeout",
        "30",
        "--generation-database",
        "none",  # no .hypothesis folder, no replay of earlier runs
        "--report",
        "json,ndjson",
        "--report-json-path",
        str(report / "report.json"),
        "--report-ndjson-path",
        str(report / "events.ndjson"),
        "--no-color",
    ]


def _text(payload: Any, limit: int = 160) -> str:
    """A request or response body from the NDJSON log, as one short line."""
    if isinstance(payload, dict) and "$base64" in payload:
        payload = base64.b64decode(payload["$base64"]).decode("utf-8", "replace")
    elif isinstance(payload, dict):
        payload = json.dumps(payload)
    text = " ".join(str(payload or "").split())
    return text if len(text) <= limit else text[:limit] + "..."


@dataclass
class FuzzTally:
    """What the NDJSON event logs of the rounds hold."""

    cases: int = 0
    responses: int = 0
    server_errors: Counter = field(default_factory=Counter)  # (status, "METHOD path") -> responses
    failed: Counter = field(default_factory=Counter)  # check name -> failing test cases
    failed_on: dict[str, Counter] = field(default_factory=dict)  # check name -> "operation -> status" -> test cases
    examples: dict[str, tuple[int, str]] = field(default_factory=dict)  # check name -> (body size, the shortest example)

    def read(self, ndjson: Path) -> None:
        with open(ndjson, encoding="utf-8") as f:
            for line in f:
                event = json.loads(line).get("ScenarioFinished")
                if event is None:
                    continue
                rec = event["recorder"]
                cases, interactions = rec.get("cases", {}), rec.get("interactions", {})
                self.cases += len(cases)

                def sent(case_id: str) -> str:  # "METHOD /path/{template}" as sent (OPTIONS for POST /x, ...)
                    case = (cases.get(case_id) or {}).get("value", {})
                    return f"{case.get('method', '?')} {case.get('path', '?')}"

                for case_id, it in interactions.items():
                    resp = it.get("response")
                    if resp is None:
                        continue
                    self.responses += 1
                    if resp["status_code"] >= 500:
                        self.server_errors[(resp["status_code"], sent(case_id))] += 1
                for case_id, checks in rec.get("checks", {}).items():
                    for check in checks:
                        if check["status"] != "failure":
                            continue
                        name = check["name"]
                        failure = (check.get("failure_info") or {}).get("failure") or {}
                        self.failed[name] += 1
                        it = interactions.get(case_id)
                        status = ((it or {}).get("response") or {}).get("status_code", "-")
                        self.failed_on.setdefault(name, Counter())[f"{sent(case_id)} -> {status}"] += 1
                        size = len(str((it or {}).get("request", {}).get("body", "")))
                        if name not in self.examples or size < self.examples[name][0]:
                            case = (cases.get(case_id) or {}).get("value", {})
                            self.examples[name] = (size, self._example(failure, it, case, event["phase"]))

    @staticmethod
    def _example(f: dict, it: dict | None, case: dict, phase: str) -> str:
        msg = next((ln.strip() for ln in (f.get("message") or "").splitlines() if ln.strip()), "")
        out = f"{f.get('code', '?')} {f.get('title', '?')} ({phase}, {f.get('operation', '?')}): {msg[:200]}"
        how = ((case.get("meta") or {}).get("phase") or {}).get("data", {}).get("description")
        if how:
            out += f"\n        generated: {how}"
        if it is not None:
            req, resp = it["request"], it.get("response") or {}
            out += f"\n        request:  {req['method']} {req['uri']} {_text(req.get('body'))}"
            out += f"\n        response: {resp.get('status_code', '-')} {_text(resp.get('content'))}"
        return out


def run_fuzz(server: ServeProcess, cases: int, seed: int, workers: int, workdir: Path) -> bool:
    """Part 1; True if schemathesis ran to the end and no response was a 5xx."""
    url = f"{server.api_url}/openapi.json"
    n_ops, n_input = operations(server.api_url)
    print(
        f"\n== part 1: schemathesis {version('schemathesis')} on {url}: {n_ops} operations "
        f"({n_input} with parameters or a body), at least {cases} test cases"
    )
    tally, total, ok, t_start = FuzzTally(), 0, True, time.perf_counter()
    # Round 1 (every phase): max-examples from the number of operations. The
    # coverage and stateful phases add cases of their own, operations without
    # inputs give one case each; a fuzzing-only top-up covers a shortfall.
    plan = [("examples,coverage,fuzzing,stateful", math.ceil(cases / n_ops))]
    for rnd in range(1, 5):
        phases, n = plan[-1]
        rdir = workdir / f"schemathesis-{rnd}"
        rdir.mkdir()
        cmd = schemathesis_cmd(url, n, seed + rnd - 1, phases, workers, rdir)
        print(f"\n-- round {rnd}: {' '.join(cmd)}", flush=True)
        t0 = time.perf_counter()
        with open(rdir / "output.txt", "wb") as out:
            rc = subprocess.run(cmd, cwd=rdir, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL).returncode
        wall = time.perf_counter() - t0
        text = (rdir / "output.txt").read_text(errors="replace")
        at = text.rfind("= SUMMARY =")
        summary = text[text.rfind("\n", 0, at) + 1 :] if at >= 0 else text[-3000:]
        print(summary.rstrip())
        print(f"   (exit {rc}; full output: {rdir / 'output.txt'})")
        try:
            report = json.loads((rdir / "report.json").read_text())
            tally.read(rdir / "events.ndjson")
        except (OSError, ValueError) as e:
            print(f"FAIL: schemathesis left no readable report ({type(e).__name__}: {e})")
            return False
        generated = report["test_cases"]["generated"]
        total += generated
        print(
            f"   round {rnd}: {generated} test cases in {wall:.1f} s ({1e3 * wall / max(generated, 1):.1f} ms per case); "
            f"stop reason: {report['stop_reason']}"
        )
        if not report["complete"] or rc not in (0, 1):
            print(f"FAIL: schemathesis did not complete (exit {rc}, stop reason {report['stop_reason']})")
            ok = False
            break
        for err in report["errors"]:
            print(f"   schemathesis error: {err['title']} x{err['count']}")
        if total >= cases or not server.alive():
            break
        plan.append(("fuzzing", math.ceil((cases - total) / max(n_input, 1))))
    wall = time.perf_counter() - t_start

    n5 = sum(tally.server_errors.values())
    print(
        f"\n-- part 1 summary: {total} test cases (the JSON reports; {tally.cases} in the event logs), "
        f"{tally.responses} responses, {wall:.0f} s ({1e3 * wall / max(total, 1):.1f} ms per case)"
    )
    if total < cases:
        print(f"FAIL: {total} test cases < --cases {cases}")
        ok = False
    print(f"server errors (5xx): {n5} responses")
    for (status, op), count in sorted(tally.server_errors.items()):
        print(f"   {status} {op}: {count}")
    if n5:
        ok = False
    print("failing checks (test cases with that check failing):")
    if not tally.failed:
        print("   none")
    for name, count in tally.failed.most_common():
        kind = "SERVER ERROR" if name == "not_a_server_error" else "conformance"
        where = ", ".join(f"{op}: {n}" for op, n in tally.failed_on[name].most_common())
        print(f"   {name:32s} {count:6d}  [{kind}]\n      on: {where}\n      e.g. {tally.examples[name][1]}")
    if not server.alive():
        print(f"FAIL: the server died during the fuzz run (exit {server.proc.returncode})\n{server.tail()}")
        ok = False
    print(f"part 1: {'PASS' if ok else 'FAIL'} ({n5} server errors)")
    return ok


# ------------------------------------------------------ part 2: hostile inputs


@dataclass
class Ctx:
    """What a row's setup and check see: the API client, the ports, the server, a scratchpad."""

    api: httpx.Client
    page_port: int
    api_port: int
    server: ServeProcess
    before: dict[str, Any] = field(default_factory=dict)  # GET /api/state before this row
    marks: dict[str, Any] = field(default_factory=dict)  # kept across rows
    notes: list[str] = field(default_factory=list)

    def state(self) -> dict[str, Any]:
        r = self.api.get("/api/state")
        r.raise_for_status()
        return r.json()


Body = bytes | Callable[[], bytes | Iterable[bytes]] | None
Check = Callable[[Ctx, httpx.Response | None], str | None]  # a problem, or None (no response: a websocket row)


@dataclass
class Case:
    """One hostile request and what it must get.

    ``path`` and header values may hold ``{api}`` and ``{page}`` (the ports).
    ``method`` "WS" is a websocket handshake on the page port (``headers["Origin"]``
    as its origin; 101 = opened). ``port="page"`` sends to the viser page.
    """

    name: str
    method: str
    path: str
    body: Body = None
    expect: int | frozenset[int] = 200
    headers: dict[str, str] = field(default_factory=dict)
    names: str | None = None  # a 422's problems must mention this field
    small: bool = False  # the response body must be < 4 KB
    fast: float | None = None  # must be answered within this many seconds
    setup: Callable[[Ctx], None] | None = None
    check: Check | None = None
    port: str = "api"


JSON = {"Content-Type": "application/json"}


def any_of(*codes: int) -> frozenset[int]:
    return frozenset(codes)


def floats(n: int) -> bytes:
    return b"[" + b", ".join([b"0.0"] * n) + b"]"


def chunked(total: int, piece: int = 64 * 1024) -> Callable[[], Iterable[bytes]]:
    """A body of ``total`` bytes sent in chunks (no Content-Length)."""

    def gen() -> Iterable[bytes]:
        yield b'{"speed": "'
        for _ in range(total // piece):
            yield b"x" * piece
        yield b'"}'

    return gen


def remember(ctx: Ctx) -> None:
    ctx.before = ctx.state()


def running(ctx: Ctx) -> None:
    ctx.api.post("/api/resume").raise_for_status()
    remember(ctx)


def paused(ctx: Ctx) -> None:
    ctx.api.post("/api/pause").raise_for_status()
    remember(ctx)


def _get(d: Any, path: str) -> Any:
    for k in path.split("."):
        d = d[k]
    return d


def unchanged(*keys: str) -> Check:
    """The run's state (dotted keys of GET /api/state) is as before the request.

    Read after SETTLE_S: the loop thread does resets and steps at its next iteration.
    """

    def check(ctx: Ctx, r: httpx.Response | None) -> str | None:
        if not ctx.before:
            return "cannot compare: the state before is unknown"
        time.sleep(SETTLE_S)
        now = ctx.state()
        moved = [f"{k}: {_get(ctx.before, k)!r} -> {_get(now, k)!r}" for k in keys if _get(now, k) != _get(ctx.before, k)]
        return "changed anyway: " + ", ".join(moved) if moved else None

    return check


def allow_lists(*methods: str) -> Check:
    def check(ctx: Ctx, r: httpx.Response | None) -> str | None:
        allow = {m.strip().upper() for m in r.headers.get("allow", "").split(",") if m.strip()}
        missing = [m for m in methods if m not in allow]
        if "allow" not in r.headers:
            return "no Allow header"
        return f"Allow: {r.headers['allow']} lacks {', '.join(missing)}" if missing else None

    return check


def rss_mark(ctx: Ctx) -> None:
    ctx.marks["rss_mb"] = ctx.server.rss_mb()


def rss_growth_below(mb: float) -> Check:
    def check(ctx: Ctx, r: httpx.Response | None) -> str | None:
        before, after = ctx.marks.get("rss_mb", math.nan), ctx.server.rss_mb()
        ctx.notes.append(
            f"server RSS {before:.0f} MB before the oversized bodies, {after:.0f} MB after ({after - before:+.0f} MB)"
        )
        return f"RSS grew by {after - before:.0f} MB (limit {mb:.0f})" if after - before > mb else None

    return check


HOSTILE: list[Case] = [
    # 1. lone surrogates (JSON escapes of U+D800): refused, and nothing is poisoned
    Case("surrogate: description", "PATCH", "/api/params", b'{"description": "\\ud800"}', 422, JSON, names="description"),
    Case("after surrogate: GET state", "GET", "/api/state"),
    Case("after surrogate: GET params", "GET", "/api/params"),
    Case("surrogate: key", "PATCH", "/api/params", b'{"\\ud800": 1}', 422, JSON),
    Case("surrogate: preset name", "POST", "/api/presets", b'{"name": "\\ud800"}', 422, JSON, names="name"),
    Case("surrogate: load yaml", "POST", "/api/load", b'{"yaml": "name: \\ud800\\n"}', 422, JSON, names="yaml"),
    Case("after surrogate: GET presets", "GET", "/api/presets"),
    # 2. NaN / Infinity (Python's json reads them)
    Case("NaN: trigger.alpha", "PATCH", "/api/params", b'{"trigger": {"alpha": NaN}}', 422, JSON, names="trigger.alpha"),
    Case("Infinity: speed", "PUT", "/api/speed", b'{"speed": Infinity}', 422, JSON),
    Case("-Infinity: speed", "PUT", "/api/speed", b'{"speed": -Infinity}', 422, JSON),
    Case("NaN: speed", "PUT", "/api/speed", b'{"speed": NaN}', 422, JSON),
    # 3. strict numbers and bools: no loose conversions
    Case("string alpha", "PATCH", "/api/params", b'{"trigger": {"alpha": "0.05"}}', 422, JSON),
    Case("bool speed", "PUT", "/api/speed", b'{"speed": true}', 422, JSON),
    Case("string speed", "PUT", "/api/speed", b'{"speed": "1"}', 422, JSON),
    Case("bool kick duration", "POST", "/api/kick", b'{"duration_s": true}', 422, JSON),
    Case("string overwrite", "POST", "/api/presets", b'{"name": "x1", "overwrite": "yes"}', 422, JSON),
    Case("valid alpha still works", "PATCH", "/api/params", b'{"trigger": {"alpha": 0.05}}', 200, JSON),
    Case("valid speed still works", "PUT", "/api/speed", b'{"speed": 1.0}', 200, JSON),
    # 4. huge arrays: over the limit 413, under it a short 422 (no echo of every element)
    Case("torque x 1,000,000", "POST", "/api/kick", lambda: b'{"torque": ' + floats(1_000_000) + b"}", 413, JSON, small=True),
    Case("torque x 20,000", "POST", "/api/kick", lambda: b'{"torque": ' + floats(20_000) + b"}", 422, JSON, small=True),
    Case(
        "controller.K x 50,000",
        "PATCH",
        "/api/params",
        lambda: b'{"controller": {"K": ' + floats(50_000) + b"}}",
        any_of(422, 413),
        JSON,
        small=True,
    ),
    # 5. deep nesting
    Case("object 10,000 deep", "PATCH", "/api/params", lambda: b'{"a": ' * 10_000 + b"1" + b"}" * 10_000, 422, JSON, small=True),
    Case(
        "array 100,000 deep: params",
        "PATCH",
        "/api/params",
        lambda: b"[" * 100_000 + b"]" * 100_000,
        any_of(413, 422),
        JSON,
        small=True,
    ),
    Case(
        "array 100,000 deep: speed",
        "PUT",
        "/api/speed",
        lambda: b"[" * 100_000 + b"]" * 100_000,
        any_of(413, 422),
        JSON,
        small=True,
    ),
    # 6. a foreign Origin changes nothing
    Case("origin evil: pause", "POST", "/api/pause", None, 403, {"Origin": EVIL}, setup=running, check=unchanged("paused")),
    Case("origin evil: reset", "POST", "/api/reset", None, 403, {"Origin": EVIL}, setup=remember, check=unchanged("run_id")),
    Case("origin evil: resume", "POST", "/api/resume", None, 403, {"Origin": EVIL}, setup=paused, check=unchanged("paused")),
    Case("origin evil: step", "POST", "/api/step", None, 403, {"Origin": EVIL}, setup=running, check=unchanged("paused")),
    Case(
        "origin evil: speed",
        "PUT",
        "/api/speed",
        b'{"speed": 2.0}',
        403,
        {**JSON, "Origin": EVIL},
        setup=remember,
        check=unchanged("speed"),
    ),
    Case(
        "origin evil: patch",
        "PATCH",
        "/api/params",
        b'{"trigger": {"alpha": 0.04}}',
        403,
        {**JSON, "Origin": EVIL},
        setup=remember,
        check=unchanged("version", "params.trigger.alpha"),
    ),
    Case(
        "origin evil: load",
        "POST",
        "/api/load",
        b'{"name": "iiwa14_paper"}',
        403,
        {**JSON, "Origin": EVIL},
        setup=remember,
        check=unchanged("run_id", "version"),
    ),
    Case("origin null: pause", "POST", "/api/pause", None, 403, {"Origin": "null"}, setup=running, check=unchanged("paused")),
    Case("origin same: resume", "POST", "/api/resume", None, 200, {"Origin": "http://127.0.0.1:{api}"}),
    Case("no origin (curl): speed", "PUT", "/api/speed", b'{"speed": 1.0}', 200, JSON),
    # 7. a foreign Host (DNS rebinding): any route, GET too
    Case("host evil: GET state", "GET", "/api/state", None, 403, {"Host": "evil.example:{api}"}),
    Case(
        "host evil: pause",
        "POST",
        "/api/pause",
        None,
        403,
        {"Host": "evil.example:{api}"},
        setup=running,
        check=unchanged("paused"),
    ),
    Case("host localhost: GET state", "GET", "/api/state", None, 200, {"Host": "localhost:{api}"}),
    Case("host 127.0.0.1: GET state", "GET", "/api/state", None, 200, {"Host": "127.0.0.1:{api}"}),
    # 8. the viser page and its websocket on port P
    Case("ws origin evil", "WS", "/", None, 403, {"Origin": EVIL}),
    Case("ws origin same", "WS", "/", None, 101, {"Origin": "http://127.0.0.1:{page}"}),
    Case("page host evil", "GET", "/", None, 403, {"Host": "evil.example:{page}"}, port="page"),
    Case("page host normal", "GET", "/", None, 200, port="page"),
    # 9. oversized bodies: refused early, without the server swallowing them
    Case(
        "10 MB body, Content-Length",
        "PUT",
        "/api/speed",
        lambda: b'{"speed": "' + b"x" * 10_000_000 + b'"}',
        413,
        JSON,
        small=True,
        fast=2.0,
        setup=rss_mark,
    ),
    Case("10 MB body, chunked", "PUT", "/api/speed", chunked(10_000_000), 413, JSON, small=True, fast=2.0),
    Case("300 KB yaml", "POST", "/api/load", lambda: json.dumps({"yaml": "a: b\n" * 60_000}).encode(), 413, JSON, small=True),
    Case("RSS after oversized bodies", "GET", "/api/health", check=rss_growth_below(100)),
    # 10. query parameters
    Case("step periods=0", "POST", "/api/step?periods=0", None, 422),
    Case("step periods=abc", "POST", "/api/step?periods=abc", None, 422),
    Case("step periods=100000", "POST", "/api/step?periods=100000", None, 422),
    Case("step periods=1", "POST", "/api/step?periods=1", None, 200),
    # 11. OPTIONS
    Case("OPTIONS params", "OPTIONS", "/api/params", None, any_of(200, 204), check=allow_lists("GET", "PATCH")),
    Case(
        "OPTIONS params, evil preflight",
        "OPTIONS",
        "/api/params",
        None,
        403,
        {"Origin": EVIL, "Access-Control-Request-Method": "PATCH"},
    ),
    # 12. an unknown method
    Case("DELETE state", "DELETE", "/api/state", None, 405, check=allow_lists()),
]


def _error_body_problems(r: httpx.Response, names: str | None) -> list[str]:
    """What is wrong with an API 4xx body (must be {"detail": {"message": str, "problems": [str, ...]}})."""
    try:
        detail = r.json()["detail"]
    except (ValueError, KeyError, TypeError):
        return ["the body is not JSON with a 'detail'"]
    if not isinstance(detail, dict) or not isinstance(detail.get("message"), str):
        return ["no detail.message"]
    if r.status_code != 422:
        return []
    problems = detail.get("problems")
    if not isinstance(problems, list) or not problems or not all(isinstance(p, str) for p in problems):
        return ["detail.problems is not a non-empty list of strings"]
    if names is not None and not any(names in p for p in problems):
        return [f"detail.problems does not name {names!r}"]
    return []


def _websocket(ctx: Ctx, origin: str) -> tuple[int, bytes]:
    """(101 if the handshake opened, else the refusal's status, body)."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    try:
        ws = connect(
            f"ws://127.0.0.1:{ctx.page_port}", origin=origin, subprotocols=[f"viser-v{version('viser')}"], open_timeout=10
        )
    except InvalidStatus as e:
        return e.response.status_code, e.response.body or b""
    ws.close()
    return 101, b""


def send(ctx: Ctx, case: Case) -> tuple[int | str, bytes, httpx.Response | None]:
    """Send one row: (status or the exception's name, body, response)."""
    fill = {"api": ctx.api_port, "page": ctx.page_port}
    headers = {k: v.format(**fill) for k, v in case.headers.items()}
    if case.method == "WS":
        status, body = _websocket(ctx, headers.get("Origin", ""))
        return status, body, None
    body = case.body() if callable(case.body) else case.body
    port = ctx.api_port if case.port == "api" else ctx.page_port
    r = ctx.api.request(case.method, f"http://127.0.0.1:{port}{case.path.format(**fill)}", content=body, headers=headers)
    return r.status_code, r.content, r


def run_case(ctx: Ctx, case: Case) -> bool:
    expect = case.expect if isinstance(case.expect, frozenset) else frozenset({case.expect})
    problems: list[str] = []
    ctx.notes = []
    got: int | str = "-"
    body, r, dt = b"", None, 0.0
    ctx.before = {}
    if case.setup is not None:
        try:
            case.setup(ctx)
        except Exception as e:  # e.g. GET /api/state is broken: still send the row
            problems.append(f"setup failed: {' '.join(f'{type(e).__name__}: {e}'.split())}"[:300])
    t0 = time.perf_counter()
    try:
        got, body, r = send(ctx, case)
    except Exception as e:  # a reset connection, a timeout: a FAIL, never a crash
        got = type(e).__name__
        problems.append(" ".join(f"{type(e).__name__}: {e}".split())[:300])
    dt = time.perf_counter() - t0
    if isinstance(got, int):
        if got not in expect:
            problems.append(f"status {got}, expected {'/'.join(map(str, sorted(expect)))}")
        if case.port == "api" and case.method != "WS" and 400 <= got < 500 and r is not None:
            problems += _error_body_problems(r, case.names)
        if case.small and len(body) >= 4096:
            problems.append(f"response of {len(body)} bytes (must be < 4096)")
        if case.fast is not None and dt > case.fast:
            problems.append(f"answered in {dt:.2f} s (must be < {case.fast:g} s)")
        if case.check is not None:
            try:
                p = case.check(ctx, r)
            except Exception as e:
                p = " ".join(f"check failed: {type(e).__name__}: {e}".split())[:300]
            if p:
                problems.append(p)
    ok = not problems
    text = " ".join(body[:400].decode("utf-8", "replace").split())[:120]
    exp = "/".join(map(str, sorted(expect)))
    print(
        f"{'PASS' if ok else 'FAIL'}  {case.name:32s} expect {exp:8s} got {str(got)[:12]:12s} {1e3 * dt:8.1f} ms "
        f"{len(body):8d} B  {text}",
        flush=True,
    )
    for p in problems + ctx.notes:
        print(f"      {'- ' if p in problems else '  '}{p}")
    return ok


def run_hostile(server: ServeProcess) -> tuple[int, int]:
    """Part 2; (cases, failures)."""
    print(f"\n== part 2: {len(HOSTILE)} hostile requests")
    api = fresh_client(server)
    ctx = Ctx(api=api, page_port=server.port, api_port=server.port + 1, server=server)
    failed = 0
    try:
        for case in HOSTILE:
            if not run_case(ctx, case):
                failed += 1
            if not server.alive():
                print(f"the server died after {case.name!r} (exit {server.proc.returncode})\n{server.tail()}")
                failed += len(HOSTILE) - HOSTILE.index(case) - 1
                break
    finally:
        api.close()
    return len(HOSTILE), failed


# ---------------------------------------------------------------------- main


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000, help="schemathesis test cases, at least (default 10000)")
    ap.add_argument("--seed", type=int, default=0, help="schemathesis seed (default 0)")
    ap.add_argument("--workers", type=int, default=1, help="schemathesis workers (default 1: reproducible with --seed)")
    ap.add_argument("--port", type=int, help="the page port P (API on P + 1; default: a free block)")
    part = ap.add_mutually_exclusive_group()
    part.add_argument("--hostile-only", action="store_true", help="only part 2 (the hostile table, ~15 s)")
    part.add_argument("--fuzz-only", action="store_true", help="only part 1 (schemathesis)")
    args = ap.parse_args()

    workdir = Path(tempfile.mkdtemp(prefix="petc-fuzz-"))
    server = ServeProcess(args.port if args.port is not None else free_port_block(4), workdir)
    results: dict[str, bool] = {}
    hostile = (0, 0)
    try:
        server.start()
        with fresh_client(server) as api:
            if not args.hostile_only:
                results["part 1: schemathesis ran --cases cases, no 5xx"] = run_fuzz(
                    server, args.cases, args.seed, args.workers, workdir
                )
                results["part 1: the loop runs at 1x afterwards"] = restore_and_check_rate(api, server, "the fuzz run")
            if not args.fuzz_only:
                hostile = run_hostile(server)
                results["part 2: every hostile case as expected"] = hostile[1] == 0
                results["part 2: healthy and at 1x afterwards"] = restore_and_check_rate(api, server, "the hostile requests")
    except Exception as e:
        print(f"\nFAIL: {type(e).__name__}: {e}")
        results["the run itself"] = False
    finally:
        server.stop()
    # A bug the API hid (an error in the simulation thread, a failed reset) leaves a traceback in the log.
    tracebacks = server.log.read_text(errors="replace").count("Traceback") if server.log.exists() else 0
    results["no traceback in the server log"] = tracebacks == 0
    if tracebacks:
        print(f"\nFAIL: {tracebacks} traceback(s) in the server log\n{server.tail(80)}")

    print("\n== summary")
    if hostile[0]:
        print(f"hostile cases: {hostile[0]}, passed {hostile[0] - hostile[1]}, failed {hostile[1]}")
    for what, ok in results.items():
        print(f"{'PASS' if ok else 'FAIL'}  {what}")
    ok = bool(results) and all(results.values())
    if ok:
        shutil.rmtree(workdir, ignore_errors=True)
    else:
        print(f"server log, schemathesis output and reports kept in {workdir}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
