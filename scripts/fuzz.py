"""A long fuzz run of every scan reader and of the map loader, each case watched for crashes and hangs.

Usage::

    python scripts/fuzz.py --minutes 10            # all readers, 2 workers
    python scripts/fuzz.py --minutes 1 --readers echo,mcap --out fuzz_out

The cases are those of ``tests/test_fuzz_readers.py`` (random bytes, mutations of small
valid files, truncations, and mutations of earlier mutations), run for as long as asked
in worker subprocesses. A case is

* ``ok``: the reader returned a result within its ranges;
* ``refused``: it raised one `LocalizerError` with a one-line message;
* a **crash**: anything else (another exception, a long or multi-line message, a Python
  warning, an out-of-range result, the worker dying);
* a **hang**: no answer within ``--timeout`` seconds (5); the worker is killed and restarted.

It prints, per reader, the cases tried and the crashes and hangs, writes every crashing
or hanging input under ``--out`` (with what happened), and exits with 1 if there was any.
"""

from __future__ import annotations

import argparse
import base64
import gzip
import json
import os
import queue
import random
import select
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def worker() -> None:
    """Answer one JSON case per line on stdin with its outcome (run in a subprocess)."""
    sys.path.insert(0, str(ROOT))
    from tests.test_fuzz_readers import check

    out = sys.stdout
    for line in sys.stdin:
        req = json.loads(line)
        data = base64.b64decode(req["data"])
        try:
            outcome, detail = check(req["reader"], data), ""
        except BaseException as err:  # a crash: report it, keep serving
            import traceback

            outcome = "crash"
            detail = "".join(traceback.format_exception_only(type(err), err)).strip()[-2000:]
        out.write(json.dumps({"outcome": outcome, "detail": detail}) + "\n")
        out.flush()


class _Worker:
    def __init__(self) -> None:
        self.proc: subprocess.Popen[bytes] | None = None
        self.start()

    def start(self) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT, env=env,
        )
        self.warm = False

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()

    def run(self, reader: str, data: bytes, timeout: float) -> tuple[str, str]:
        assert self.proc is not None and self.proc.stdin is not None and self.proc.stdout is not None
        req = json.dumps({"reader": reader, "data": base64.b64encode(data).decode()}) + "\n"
        try:
            self.proc.stdin.write(req.encode())
            self.proc.stdin.flush()
        except BrokenPipeError:
            self.kill()
            self.start()
            return "crash", "the worker died before the case"
        # The first case of a fresh worker also pays its imports and its kernel loads.
        limit = timeout if self.warm else timeout + 60.0
        ready, _, _ = select.select([self.proc.stdout], [], [], limit)
        if not ready:
            self.kill()
            self.start()
            return "hang", f"no answer within {limit:.0f} s"
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            self.start()
            return "crash", f"the worker died (exit status {code})"
        self.warm = True
        answer = json.loads(line)
        return answer["outcome"], answer["detail"]


def _cases(readers: list[str], rng: random.Random, seeds: dict[str, bytes]):  # type: ignore[no-untyped-def]
    """An endless stream of ``(reader, kind, data)``, round-robin over the readers."""
    from tests.test_fuzz_readers import fix_png_crcs, mutate

    pools: dict[str, list[bytes]] = {r: [] for r in readers}
    while True:
        for reader in readers:
            seed = seeds[reader]
            roll = rng.random()
            if roll < 0.15:
                yield reader, "random", rng.randbytes(rng.choice((16, 256, 4096)))
            elif roll < 0.25:
                yield reader, "truncated", seed[: rng.randrange(len(seed) + 1)]
            elif roll < 0.40 and pools[reader]:
                yield reader, "deep", mutate(rng.choice(pools[reader]), rng)
            elif roll < 0.70 and reader.endswith("_gz"):  # valid gzip, damaged text
                yield reader, "inner", gzip.compress(mutate(gzip.decompress(seed), rng), 1)
            elif roll < 0.70 and reader == "map_png":  # valid CRCs, damaged chunks: for libpng
                yield reader, "inner", fix_png_crcs(mutate(seed, rng))
            else:
                data = mutate(seed, rng)
                if len(pools[reader]) < 200:
                    pools[reader].append(data)
                else:
                    pools[reader][rng.randrange(200)] = data
                yield reader, "mutation", data


def main(argv: list[str] | None = None) -> int:
    """Run the fuzz loop; return 1 when any case crashed or hung."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--readers", default="", help="comma-separated (default: all)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds before a case is a hang")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("fuzz_out"))
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker()
        return 0
    sys.path.insert(0, str(ROOT))
    from tests.test_fuzz_readers import READERS, seed

    readers = [r for r in args.readers.split(",") if r] or READERS
    unknown = sorted(set(readers) - set(READERS))
    if unknown:
        parser.error(f"unknown readers {unknown}; known: {', '.join(READERS)}")
    seeds = {r: seed(r) for r in readers}
    cases = _cases(readers, random.Random(args.seed), seeds)
    lock = threading.Lock()
    counts: dict[str, Counter[str]] = defaultdict(Counter)
    slowest: dict[str, float] = defaultdict(float)
    found: list[tuple[str, str, str, bytes]] = []
    deadline = time.monotonic() + 60.0 * args.minutes
    work: queue.Queue[tuple[str, str, bytes]] = queue.Queue(maxsize=4 * args.workers)

    def feed() -> None:
        while time.monotonic() < deadline:
            try:
                work.put(next(cases), timeout=1.0)
            except queue.Full:
                continue
        for _ in range(args.workers):
            work.put(("", "", b""))

    def run() -> None:
        w = _Worker()
        try:
            while True:
                reader, kind, data = work.get()
                if not reader:
                    return
                t0 = time.monotonic()
                was_warm = w.warm
                outcome, detail = w.run(reader, data, args.timeout)
                took = time.monotonic() - t0
                with lock:
                    counts[reader][outcome] += 1
                    counts[reader]["tried"] += 1
                    if was_warm:
                        slowest[reader] = max(slowest[reader], took)
                    if outcome in ("crash", "hang"):
                        found.append((reader, outcome, f"{kind}: {detail}", data))
        finally:
            w.kill()

    threads = [threading.Thread(target=feed, daemon=True)] + [
        threading.Thread(target=run, daemon=True) for _ in range(args.workers)
    ]
    for t in threads:
        t.start()
    for t in threads[1:]:
        t.join()
    if found:
        args.out.mkdir(parents=True, exist_ok=True)
        for n, (reader, outcome, detail, data) in enumerate(found):
            stem = args.out / f"{reader}-{outcome}-{n:04d}"
            stem.with_suffix(".bin").write_bytes(data)
            stem.with_suffix(".txt").write_text(detail + "\n")
    print(f"{'reader':<10} {'tried':>8} {'ok':>8} {'refused':>8} {'crashes':>8} {'hangs':>6} {'slowest s':>9}")
    for reader in readers:
        c = counts[reader]
        print(f"{reader:<10} {c['tried']:>8} {c['ok']:>8} {c['refused']:>8} {c['crash']:>8} {c['hang']:>6} "
              f"{slowest[reader]:>9.2f}")
    total = sum((counts[r] for r in readers), Counter())
    print(f"{'all':<10} {total['tried']:>8} {total['ok']:>8} {total['refused']:>8} {total['crash']:>8} "
          f"{total['hang']:>6}")
    for reader, outcome, detail, _ in found[:20]:
        print(f"{outcome}: {reader}: {detail.splitlines()[-1][:300] if detail else ''}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
