"""Speed and memory of the embedded service on loopback: uploads, upload to labeled, 1 and 2 workers.

    python benchmarks/service.py [--quick] [--skip-labeling] [--upload-mb 150] [--big-mb 1024] [--clip-seconds 10]
                                 [--size 960x540] [--episodes 4] [--episode-frames 30] [--cores N]

Each part runs `surgvil-label serve` (SQLite, filesystem broker) on a free port of 127.0.0.1
in a fresh data folder under the temporary folder (surgvil-bench/): 1. the upload of an H.264 noise video (the API
decodes it to validate it) and the API process's memory; 2. the API's memory while a file
that is not a video streams in (it should stay flat); 3. a synthetic clip from upload to
labeled, per status; 4. short episodes labeled by 1, then 2 `surgvil-label worker`s beside
`serve --no-worker`, sharing the cores through OMP_NUM_THREADS.
"""

import argparse
import contextlib
import datetime as dt
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np

from surgvil_label.synth import SynthConfig, synthesize_episode
from surgvil_label.video import open_video_writer, probe_video

ROOT = Path(tempfile.gettempdir()) / "surgvil-bench"
CLI = str(Path(sys.executable).with_name("surgvil-label"))
QUICK = {"upload_mb": 20, "big_mb": 64, "clip_seconds": 2, "episodes": 2, "episode_frames": 10}
MB = 1 << 20
MAX_UPLOAD_MB = 1 << 16  # SURGVIL_MAX_UPLOAD_MB: no upload here comes near it


class Service:
    """`surgvil-label serve` in a fresh data folder, and any `surgvil-label worker`s beside it; a context manager."""

    def __init__(self, folder: Path, *, embedded_worker: bool):
        self.folder, self.embedded_worker, port = folder, embedded_worker, free_port()
        self.env = {**os.environ, "SURGVIL_DATA_DIR": str(folder / "data"), "SURGVIL_HOST": "127.0.0.1",
                    "SURGVIL_PORT": str(port), "SURGVIL_VIEWER_PORT": str(free_port()), "SURGVIL_DEMO": "false",
                    "SURGVIL_MAX_UPLOAD_MB": str(MAX_UPLOAD_MB)}
        self.base_url = f"http://127.0.0.1:{port}"
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.next_log = 0

    def __enter__(self) -> "Service":
        self.folder.mkdir(parents=True)
        try:
            token = subprocess.run([CLI, "token", "create", "--role", "admin", "--name", "bench"], env=self.env,
                                   check=True, capture_output=True, text=True).stdout.strip()
            self.client = httpx.Client(base_url=self.base_url, headers={"Authorization": f"Bearer {token}"},
                                       timeout=httpx.Timeout(900.0))
            self.api = self._start(["serve"] + ([] if self.embedded_worker else ["--no-worker"]), "serve.log")
            wait_until(self._healthy, 120, "the API to answer /healthz", self.api)
            if self.embedded_worker:
                wait_until(lambda: _says_ready(self.folder / "serve.log"), 120, "the worker", self.api)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *_) -> None:
        try:
            self.stop_workers()
            if self.api is not None:
                _stop(self.api, signal.SIGINT, 60)  # uvicorn shuts down, then stops its embedded worker
        finally:  # even when a stop was interrupted: no process of ours outlives the benchmark
            for process in [*self.workers, self.api]:
                if process is not None:
                    _kill_group(process)
            if hasattr(self, "client"):
                self.client.close()
            shutil.rmtree(self.folder, ignore_errors=True)

    def start_workers(self, n: int, threads: int) -> None:
        """`n` worker processes with OMP_NUM_THREADS=`threads`; returns once each says it is ready."""
        logs = [self.folder / f"worker-{self.next_log + i}.log" for i in range(n)]
        self.next_log += n
        for log in logs:
            self.workers.append(self._start(["worker"], log.name, OMP_NUM_THREADS=str(threads)))
        for log, worker in zip(logs, self.workers[-n:]):
            wait_until(lambda log=log: _says_ready(log), 120, f"{log.stem} to be ready", worker)

    def stop_workers(self) -> None:
        for worker in self.workers:
            _stop(worker, signal.SIGQUIT, 15)  # Celery's cold shutdown: the benchmark is over
        self.workers = []

    def _start(self, args: list[str], log: str, **env) -> subprocess.Popen:
        with open(self.folder / log, "ab") as out:
            return subprocess.Popen([CLI, *args], env={**self.env, **env}, stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)

    def _healthy(self) -> bool:
        try:
            return self.client.get("/healthz").status_code == 200
        except httpx.TransportError:
            return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout_s: float, what: str, process: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if process is not None and process.poll() is not None:
            raise RuntimeError(f"{' '.join(map(str, process.args[1:]))} exited ({process.returncode}) "
                               f"while waiting for {what}; see its log")
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.2)


def _says_ready(log: Path) -> bool:
    return log.exists() and " ready." in log.read_text(errors="replace")  # Celery's "surgvil-<pid>@host ready."


def _stop(process: subprocess.Popen, sig: int, timeout_s: float) -> None:
    """Asks the process to stop, then kills what is left of its process group (its own children)."""
    if process.poll() is None:
        process.send_signal(sig)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            print(f"  ({process.args[1]} did not stop in {timeout_s} s; killed)")
    _kill_group(process)


def _kill_group(process: subprocess.Popen) -> None:
    """SIGKILL to the process group it leads (it and its children, `start_new_session`), then reaps it."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


def memory_mb(pid: int) -> dict[str, float]:
    """VmRSS and VmHWM (peak RSS) of a process, in MiB."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    return {key: int(fields[key].split()[0]) / 1024 for key in ("VmRSS", "VmHWM")}


def reset_peak(pid: int) -> None:
    Path(f"/proc/{pid}/clear_refs").write_text("5")  # VmHWM := VmRSS (Linux >= 4.0)


@contextlib.contextmanager
def sampling_rss(pid: int, interval_s: float = 0.05) -> Iterator[list[float]]:
    """VmRSS of a process in MiB, sampled every `interval_s` in a thread while the block runs."""
    samples, done = [memory_mb(pid)["VmRSS"]], threading.Event()

    def sample() -> None:
        while not done.wait(interval_s):
            samples.append(memory_mb(pid)["VmRSS"])

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    try:
        yield samples
    finally:
        done.set()
        thread.join()
        samples.append(memory_mb(pid)["VmRSS"])


def noise_video(path: Path, megabytes: float, width: int, height: int) -> int:
    """Writes a decodable H.264 video of about `megabytes` MiB, fresh noise in every frame; returns its frames."""
    rng = np.random.default_rng(0)

    def write(target: Path, frames: int) -> None:
        with open_video_writer(target, width, height, 30.0) as writer:
            for _ in range(frames):
                writer.write(rng.integers(0, 256, (height, width, 3), dtype=np.uint8))

    write(path, 30)  # x264 gives noise a steady size per frame, the first (intra) frame aside
    frames = math.ceil(megabytes * MB / (path.stat().st_size / 30))
    write(path, frames)
    return frames


def upload(client: httpx.Client, video: Path, **fields) -> tuple[httpx.Response, float]:
    """POST /api/v1/videos streaming `video` from disk; returns the response and its wall time in seconds."""
    form = {"instrument": "lnd", "task": "benchmark upload", **fields}
    started = time.perf_counter()
    with open(video, "rb") as f:
        response = client.post("/api/v1/videos", data=form, files={"file": (video.name, f, "video/mp4")})
    return response, time.perf_counter() - started


def expect(response: httpx.Response, status: int) -> dict:
    if response.status_code != status:
        raise RuntimeError(f"{response.request.method} {response.request.url.path}: expected {status}, "
                           f"got {response.status_code}: {response.text[:500]}")
    return response.json()


def bench_upload(service: Service, work: Path, megabytes: float, size: tuple[int, int]) -> None:
    video = work / "noise.mp4"
    frames = noise_video(video, megabytes, *size)
    mb = video.stat().st_size / MB
    started = time.perf_counter()
    probe_video(video)
    decode_s = time.perf_counter() - started
    pid = service.api.pid
    before = memory_mb(pid)["VmRSS"]
    reset_peak(pid)
    response, seconds = upload(service.client, video)
    expect(response, 201)
    after = memory_mb(pid)
    print(f"1. upload of a {mb:.1f} MB H.264 video ({size[0]}x{size[1]}, {frames} frames of noise)")
    print(f"   request {seconds:.2f} s, {mb / seconds:.1f} MB/s, decoding on the server included "
          f"(one full decode takes {decode_s:.2f} s in this process)")
    print(f"   API RSS before {before:.0f} MB, peak during {after['VmHWM']:.0f} MB (VmHWM), "
          f"after {after['VmRSS']:.0f} MB")
    video.unlink()


def bench_big_upload(service: Service, work: Path, megabytes: int) -> None:
    big = work / "big.bin"
    block = np.random.default_rng(1).integers(0, 256, MB, dtype=np.uint8).tobytes()
    with open(big, "wb") as f:
        for _ in range(megabytes):
            f.write(block)
    try:
        pid = service.api.pid
        reset_peak(pid)
        with sampling_rss(pid) as rss:
            response, seconds = upload(service.client, big)
        peak = memory_mb(pid)["VmHWM"]
    finally:
        big.unlink()
    print(f"2. upload of a {megabytes} MB file that is not a video, streamed from disk "
          f"(answered {response.status_code})")
    print(f"   request {seconds:.2f} s, {megabytes / seconds:.1f} MB/s")
    print(f"   API RSS start {rss[0]:.0f} MB, peak {max(rss):.0f} MB (VmHWM {peak:.0f} MB), "
          f"end {rss[-1]:.0f} MB; {len(rss)} samples 50 ms apart")


def synthetic_clip(folder: Path, frames: int, size: tuple[int, int]) -> Path:
    """A synthetic needle-driver episode folder (video.mp4, camera.json, ...) of `frames` frames at 30 fps."""
    return synthesize_episode(folder, SynthConfig(frames=frames, width=size[0], height=size[1], seed=1)).path


def wait_labeled(client: httpx.Client, episode_ids: list[int], timeout_s: float = 3600) -> float:
    """Polls every 0.5 s until every episode is labeled; returns the perf_counter time it saw the last one."""
    deadline, pending = time.monotonic() + timeout_s, set(episode_ids)
    while True:
        for episode_id in sorted(pending):
            episode = expect(client.get(f"/api/v1/episodes/{episode_id}"), 200)
            if episode["status"] == "failed":
                raise RuntimeError(f"episode {episode_id} failed: {episode['error']}")
            if episode["status"] == "labeled":
                pending.discard(episode_id)
        if not pending:
            return time.perf_counter()
        if time.monotonic() > deadline:
            raise RuntimeError(f"episodes {sorted(pending)} not labeled after {timeout_s} s")
        time.sleep(0.5)


def status_seconds(events: list[dict]) -> dict[str, float]:
    """Seconds spent in each status, from the episode's status-change events."""
    changes = [(dt.datetime.fromisoformat(e["at"]), e["detail"]["to"]) for e in events if e["action"] == "status"]
    return {status: (later - at).total_seconds() for (at, status), (later, _) in zip(changes, changes[1:])}


def bench_labeling(work: Path, seconds: float, size: tuple[int, int]) -> None:
    frames = round(seconds * 30)
    clip = synthetic_clip(work / "clip", frames, size)
    with Service(work / "service-3", embedded_worker=True) as service:
        started = time.perf_counter()
        response, upload_s = upload(service.client, clip / "video.mp4", camera=(clip / "camera.json").read_text())
        episode_id = expect(response, 201)["episodes"][0]["id"]
        total = wait_labeled(service.client, [episode_id]) - started
        stages = status_seconds(expect(service.client.get(f"/api/v1/episodes/{episode_id}/events"), 200))
    shutil.rmtree(clip)
    print(f"3. a {seconds:g} s synthetic clip ({size[0]}x{size[1]}, {frames} frames), the embedded worker, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    print(f"   upload to labeled {total:.1f} s (upload request {upload_s:.2f} s; polled every 0.5 s)")
    print("   " + ", ".join(f"{status} {s:.1f} s" for status, s in stages.items()) + "  (fitting: fit and finish)")


def bench_workers(work: Path, episodes: int, frames: int, size: tuple[int, int], cores: int) -> None:
    clip = synthetic_clip(work / "episodes", episodes * frames, size)
    ranges = json.dumps([[k * frames, (k + 1) * frames] for k in range(episodes)])
    print(f"4. {episodes} episodes of {frames} frames ({size[0]}x{size[1]}) from one upload, "
          f"workers beside `serve --no-worker` sharing {cores} cores; first-task model loading included")
    with Service(work / "service-4", embedded_worker=False) as service:
        for n in (1, 2):
            threads = max(1, cores // n)
            service.start_workers(n, threads)
            started = time.perf_counter()
            response, _ = upload(service.client, clip / "video.mp4", camera=(clip / "camera.json").read_text(),
                                 episodes=ranges)
            ids = [e["id"] for e in expect(response, 201)["episodes"]]
            seconds = wait_labeled(service.client, ids) - started
            service.stop_workers()
            print(f"   {n} worker{'s' if n > 1 else ' '} (OMP_NUM_THREADS={threads} each): {seconds:6.1f} s, "
                  f"{episodes / seconds * 60:5.2f} episodes/min, {episodes * frames / seconds:5.2f} frames/s")
    shutil.rmtree(clip)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small sizes, to check that the benchmark runs")
    parser.add_argument("--skip-labeling", action="store_true", help="parts 1-2 only: uploads and memory")
    parser.add_argument("--upload-mb", type=float, default=150, help="size of the video of part 1")
    parser.add_argument("--big-mb", type=int, default=1024, help="size of the file of part 2")
    parser.add_argument("--clip-seconds", type=float, default=10, help="length of the clip of part 3, at 30 fps")
    parser.add_argument("--size", default="960x540", help="frame size of every video")
    parser.add_argument("--episodes", type=int, default=4, help="episodes of part 4")
    parser.add_argument("--episode-frames", type=int, default=30, help="frames per episode of part 4")
    parser.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)),
                        help="cores the workers of part 4 share (OMP_NUM_THREADS = cores / workers); "
                             "default: all this process may use")
    if parser.parse_args().quick:  # its sizes become the defaults; options given still win
        parser.set_defaults(**QUICK)
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the clean-up below on a plain kill too
    ROOT.mkdir(exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=ROOT))
    print(f"surgvil-label service on 127.0.0.1 (SQLite, filesystem broker); {len(os.sched_getaffinity(0))} cores, "
          f"load average {os.getloadavg()[0]:.1f} at the start; work folder {work}")
    try:
        with Service(work / "service-1", embedded_worker=False) as service:
            bench_upload(service, work, args.upload_mb, size)
            bench_big_upload(service, work, args.big_mb)
        if not args.skip_labeling:
            bench_labeling(work, args.clip_seconds, size)
            bench_workers(work, args.episodes, args.episode_frames, size, args.cores)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
