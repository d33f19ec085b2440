"""The embedded service under load on loopback: concurrent uploads, concurrent episode lists, a queue across workers.

    python benchmarks/load.py [--quick] [--uploads 50] [--reads 200] [--episodes 100] [--labeled 4]
                              [--workers 2] [--timeout 1500]

`surgvil-label serve --no-worker` (SQLite, filesystem broker, no 3D view) runs on a free port
of 127.0.0.1 in a fresh data folder under the temporary folder (surgvil-bench/). 1. `--uploads` 64x48 H.264 noise
clips of 12 frames, each its own seed (so each is stored), sent at once: latency, errors, the
API's peak memory (VmHWM). 2. `--reads` GET /api/v1/episodes at once, the same figures.
3. In a second fresh service, `--episodes` 2-frame episodes from two uploads, labeled by
`--workers` `surgvil-label worker`s (OMP_NUM_THREADS=1 each): `--labeled` of them from a
160x96 synthetic clip (segment, fit, finish: labeled; one fit took 100-220 s on 2 busy cores), the rest
from a noise clip (the fit refuses it: failed in a second). Every episode must reach a final
state with each stage claimed once (`jobs.attempts == 1`); duplicates and losses are printed.
Figures only, nothing asserted; --timeout bounds the whole run, clean-up included.
"""

import argparse
import datetime as dt
import json
import os
import re
import shutil
import signal
import sqlite3
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing
from pathlib import Path

import httpx
import numpy as np

# benchmarks/ is not a package: run as a script, its folder is on sys.path
from service import ROOT, Service, expect, memory_mb, reset_peak, synthetic_clip, upload
from surgvil_label.video import open_video_writer

QUICK = {"uploads": 5, "reads": 20, "episodes": 6, "labeled": 2}
EPISODE_FRAMES = 2
SYNTH_SIZE, NOISE_SIZE = (160, 96), (64, 48)
STAGES = ("segment", "fit", "finish")
FINAL = ("labeled", "accepted", "rejected", "failed")
REQUEST_TIMEOUT_S = 300
CLEANUP_S = 150  # part 3 stops waiting this long before --timeout; the API stops in <= 60 s, workers 15 s each


def noise_clip(path: Path, frames: int, seed: int) -> Path:
    """A decodable H.264 clip of `frames` frames of noise, NOISE_SIZE pixels, 30 fps; no instrument in it."""
    width, height = NOISE_SIZE
    rng = np.random.default_rng(seed)
    with open_video_writer(path, width, height, 30.0) as writer:
        for _ in range(frames):
            writer.write(rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
    return path


def at_once(service: Service, n: int, send, expected: int) -> list[tuple[float, str | None]]:
    """Sends `send(client, i)` for i < n from n threads released together; returns (seconds, failure or None)."""
    barrier = threading.Barrier(n)

    def one(i: int) -> tuple[float, str | None]:
        barrier.wait(timeout=60)
        started = time.perf_counter()
        try:
            response = send(client, i)
        except httpx.HTTPError as e:
            return time.perf_counter() - started, f"{type(e).__name__}: {e}"
        seconds = time.perf_counter() - started
        return seconds, None if response.status_code == expected else f"{response.status_code} {response.text[:160]}"

    limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
    with httpx.Client(base_url=service.base_url, headers=service.client.headers, limits=limits,
                      timeout=httpx.Timeout(REQUEST_TIMEOUT_S)) as client, ThreadPoolExecutor(n) as pool:
        return list(pool.map(one, range(n), timeout=REQUEST_TIMEOUT_S + 90))


def report(results: list[tuple[float, str | None]], pid: int, before_mb: float) -> None:
    """Latency over every request, errors included (a 500 after a minute is what a client waits for)."""
    seconds = [s for s, _ in results]
    p50, p99 = np.percentile(seconds, [50, 99])
    good = [s for s, error in results if error is None]
    print(f"   latency p50 {p50 * 1000:.0f} ms, p99 {p99 * 1000:.0f} ms, max {max(seconds) * 1000:.0f} ms; "
          f"{len(good)} answered as expected" + (f" (their p50 {np.median(good) * 1000:.0f} ms)" if good else ""))
    errors = [error for _, error in results if error is not None]
    kinds = "".join(f"\n     {count} x {error}" for error, count in Counter(errors).items())
    print(f"   errors: {len(errors)}{kinds}")
    after = memory_mb(pid)
    print(f"   API RSS before {before_mb:.0f} MB, peak {after['VmHWM']:.0f} MB (VmHWM), after {after['VmRSS']:.0f} MB")


def bench_uploads(service: Service, work: Path, n: int) -> None:
    videos = [noise_clip(work / f"noise-{i}.mp4", 12, seed=i) for i in range(n)]
    pid = service.api.pid
    before = memory_mb(pid)["VmRSS"]
    reset_peak(pid)
    results = at_once(service, n, lambda client, i: upload(client, videos[i])[0], 201)
    print(f"1. {n} concurrent uploads of {NOISE_SIZE[0]}x{NOISE_SIZE[1]} H.264 clips of 12 noise frames "
          f"(~{videos[0].stat().st_size / 1024:.0f} KB each, distinct contents)")
    report(results, pid, before)
    stored = expect(service.client.get("/api/v1/videos", params={"page_size": 1}), 200)["total"]
    listed = expect(service.client.get("/api/v1/episodes", params={"page_size": 500}), 200)["items"]
    print(f"   videos stored: {stored} of {n}; their episodes: {dict(Counter(e['status'] for e in listed))} "
          "(each should be queued: no worker runs here)")
    for video in videos:
        video.unlink()


def bench_reads(service: Service, n: int) -> None:
    pid = service.api.pid
    before = memory_mb(pid)["VmRSS"]
    total = expect(service.client.get("/api/v1/episodes"), 200)["total"]
    reset_peak(pid)
    results = at_once(service, n, lambda client, i: client.get("/api/v1/episodes"), 200)
    print(f"2. {n} concurrent GET /api/v1/episodes ({total} episodes, the default page of 50)")
    report(results, pid, before)


def queue_uploads(service: Service, work: Path, episodes: int, labeled: int) -> dict[int, str]:
    """Uploads the synthetic clip and the noise clip with 2-frame episode ranges; returns each episode's kind."""
    kinds = {}
    clips = []
    if labeled:
        clip = synthetic_clip(work / "synthetic", labeled * EPISODE_FRAMES, SYNTH_SIZE)
        clips.append(("synthetic", labeled, clip / "video.mp4", {"camera": (clip / "camera.json").read_text()}))
    if episodes > labeled:
        noise = noise_clip(work / "queue-noise.mp4", (episodes - labeled) * EPISODE_FRAMES, seed=10_000)
        clips.append(("noise", episodes - labeled, noise, {}))
    for kind, count, video, fields in clips:
        ranges = [[k * EPISODE_FRAMES, (k + 1) * EPISODE_FRAMES] for k in range(count)]
        response, _ = upload(service.client, video, episodes=json.dumps(ranges), **fields)
        kinds.update({e["id"]: kind for e in expect(response, 201)["episodes"]})
    return kinds


def statuses(db: Path) -> dict[int, str]:
    with closing(sqlite3.connect(db, timeout=30)) as connection:
        return dict(connection.execute("SELECT id, status FROM episodes"))


def wait_final(service: Service, db: Path, ids: list[int], deadline: float) -> float | None:
    """Polls the database every 0.5 s until every episode is final; the perf_counter time then, None at the deadline."""
    last_print = time.monotonic()
    while True:
        now = statuses(db)
        if all(now.get(i) in FINAL for i in ids):
            return time.perf_counter()
        if time.monotonic() > deadline:
            return None
        if time.monotonic() - last_print > 60:
            last_print = time.monotonic()
            print(f"   ... {dict(Counter(now.get(i) for i in ids))}", flush=True)
        for worker in service.workers:
            if worker.poll() is not None:
                print(f"   a worker exited ({worker.returncode}); see its log")
                return None
        time.sleep(0.5)


def check_jobs(db: Path, kinds: dict[int, str]) -> None:
    """Per episode: a final status, stages claimed in order and each once, one run; prints what is not so."""
    with closing(sqlite3.connect(db, timeout=30)) as connection:
        episodes = {i: (status, error) for i, status, error in
                    connection.execute("SELECT id, status, error FROM episodes")}
        jobs = connection.execute("SELECT episode_id, run_id, stage, status, attempts, started_at, finished_at "
                                  "FROM jobs").fetchall()
    by_episode, seconds = defaultdict(list), defaultdict(list)
    for job in jobs:
        by_episode[job[0]].append(job)
        if job[6]:
            seconds[(kinds.get(job[0]), job[2])].append(_seconds(job[5], job[6]))
    outcomes, lost, twice, odd = Counter(), [], [], []
    for episode_id, kind in kinds.items():
        status, error = episodes[episode_id]
        rows = sorted(by_episode[episode_id], key=lambda job: STAGES.index(job[2]))
        outcomes[(kind, status, (error or "")[:100])] += 1
        if status not in FINAL:
            lost.append(episode_id)
        if len({job[1] for job in rows}) > 1 or any(job[4] != 1 for job in rows):
            twice.append(episode_id)
        if status in FINAL and not _consistent(status, rows):
            odd.append(episode_id)
    for (kind, status, error), count in sorted(outcomes.items()):
        print(f"   {kind}: {count} {status}" + (f" ({error})" if error else ""))
    print(f"   not final at the end (lost): {len(lost)} {lost[:20]}")
    print(f"   a stage claimed more than once or a second run (attempts != 1): {len(twice)} {twice[:20]}")
    print(f"   final but jobs missing, out of order or still running: {len(odd)} {odd[:20]}")
    print("   mean stage seconds (jobs table): " + ", ".join(
        f"{kind} {stage} {np.mean(s):.1f} s" for (kind, stage), s in sorted(seconds.items(), key=str)))


def _consistent(status: str, rows: list) -> bool:
    stages = [job[2] for job in rows]
    if status == "failed":
        ends = [job[3] for job in rows]
        return tuple(stages) == STAGES[:len(stages)] and ends == ["done"] * (len(rows) - 1) + ["failed"]
    return tuple(stages) == STAGES and all(job[3] == "done" for job in rows)


def _seconds(started: str, finished: str) -> float:
    return (dt.datetime.fromisoformat(finished) - dt.datetime.fromisoformat(started)).total_seconds()


def worker_messages(service: Service) -> None:
    """What the worker logs say: stage messages received, task ids received twice, recovery resends."""
    received, resent = Counter(), 0
    for log in service.folder.glob("worker-*.log"):
        text = log.read_text(errors="replace")
        received.update(re.findall(r"Task surgvil\.\w+\[([0-9a-f-]+)\] received", text))
        resent += text.count("was lost; sending it again")
    twice = sum(1 for count in received.values() if count > 1)
    print(f"   stage messages received by the workers: {sum(received.values())}, task ids received twice: {twice}, "
          f"sent again by the recovery: {resent}")


def bench_queue(work: Path, args, deadline: float) -> None:
    print(f"3. {args.episodes} episodes of {EPISODE_FRAMES} frames across {args.workers} workers (OMP_NUM_THREADS=1 "
          f"each): {args.labeled} from a {SYNTH_SIZE[0]}x{SYNTH_SIZE[1]} synthetic clip, "
          f"{args.episodes - args.labeled} from a {NOISE_SIZE[0]}x{NOISE_SIZE[1]} noise clip; model loading included",
          flush=True)
    with quiet_service(work / "service-queue") as service:
        service.start_workers(args.workers, threads=1)
        started = time.perf_counter()
        kinds = queue_uploads(service, work, args.episodes, args.labeled)
        db = service.folder / "data" / "surgvil.db"
        finished = wait_final(service, db, list(kinds), deadline - CLEANUP_S)
        if finished is None:
            print(f"   stopped waiting after {time.perf_counter() - started:.0f} s")
        else:
            seconds = finished - started
            print(f"   all final after {seconds:.1f} s (uploads included; polled every 0.5 s): "
                  f"{len(kinds) / seconds * 60:.1f} episodes/min")
        check_jobs(db, kinds)
        worker_messages(service)


def quiet_service(folder: Path) -> Service:
    service = Service(folder, embedded_worker=False)
    service.env["SURGVIL_VIEWER_PORT"] = "0"  # no 3D view: it is not under test
    return service


def on_timeout(*_) -> None:
    raise TimeoutError("the run reached --timeout; stopping")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="5 uploads, 20 reads, 6 episodes (2 labeled)")
    parser.add_argument("--uploads", type=int, default=50, help="concurrent uploads of part 1")
    parser.add_argument("--reads", type=int, default=200, help="concurrent episode lists of part 2")
    parser.add_argument("--episodes", type=int, default=100, help="episodes queued in part 3")
    parser.add_argument("--labeled", type=int, default=4, help="of those, from the synthetic clip (minutes "
                                                                "of fitting each); the rest fail fast on noise")
    parser.add_argument("--workers", type=int, default=2, help="`surgvil-label worker` processes of part 3")
    parser.add_argument("--timeout", type=float, default=1500, help="seconds for the whole run, clean-up included")
    if parser.parse_args().quick:  # its sizes become the defaults; options given still win
        parser.set_defaults(**QUICK)
    args = parser.parse_args()
    if not 0 <= args.labeled <= args.episodes or min(args.uploads, args.reads, args.episodes, args.workers) < 1:
        parser.error("--uploads, --reads, --episodes and --workers must be >= 1, and 0 <= --labeled <= --episodes")
    deadline = time.monotonic() + args.timeout
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the clean-up below on a plain kill too
    signal.signal(signal.SIGALRM, on_timeout)
    signal.alarm(max(1, int(args.timeout - CLEANUP_S + 50)))  # the backstop for a wait that hangs despite its timeout
    ROOT.mkdir(exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=ROOT))
    print(f"surgvil-label service on 127.0.0.1 (SQLite, filesystem broker); {len(os.sched_getaffinity(0))} cores, "
          f"load average {os.getloadavg()[0]:.1f} at the start; work folder {work}", flush=True)
    try:
        with quiet_service(work / "service-api") as service:
            bench_uploads(service, work, args.uploads)
            bench_reads(service, args.reads)
        bench_queue(work, args, deadline)
    finally:
        signal.alarm(0)
        shutil.rmtree(work, ignore_errors=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
