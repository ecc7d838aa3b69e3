"""Benchmark the viewer's timeline: how fast the posed splats of an avatar update in the browser.

The avatar (an avatar file, or by default a fresh upsampled Anny avatar of 54,848 Gaussians with a
garment on the lower body: timings do not depend on fitted values, only on the sizes) is posed on a
built-in motion. ``--like paper`` makes the fresh avatar as the ``paper`` preset fits it: isotropic,
opacity 1, and a larger cloth set (8,402 Gaussians; a 30-step ``paper`` fit of the default subject
decomposed 8,460). Measured in one run:

* uncached posing, side by side: frames per second of posing and packing frames one after another
  (of wall time, and of the posing thread's CPU time: what a core to itself would give, roughly)
  as the timeline asks for them, the old way (each frame through ``drive_frame``, then quaternion
  covariances and the packing: what the viewer did before ``SequenceDriver``) and the viewer's
  :class:`~monocloth_warp.viewer.frames.FramePoser` (a fresh one: its first frame, then the rest
  in order); the old path's frames are timed half before and half after the new one's, against drift,
  and the new path's median frame is reported beside its rate;
* the viewer: :class:`~monocloth_warp.viewer.avatar_view.AvatarViewer` served on a free port with a
  websocket client connected that reads everything the server sends; the seconds its cache takes to
  pose every frame, then updates per second of stepping the timeline over cached frames (the frame
  slider moved, as a browser or the play button moves it: every part's buffer and the skeleton handed
  to viser), and the updates per second the client received over the same seconds.

    python examples/benchmarks/bench_viewer.py [--avatar PATH | --like upsampled|paper] [--frames 30]
        [--old-frames 4] [--seconds 5] [--threads 1] [--device cpu|cuda] [--posing-only] [--json PATH]

Needs the viewer extra (pip install -e '.[viewer]'), except with ``--posing-only`` (the uncached posing
alone, no server). On another device than the CPU it also poses the first frames on the CPU and
prints the largest difference of the posed means. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import sys
import threading
import time
from pathlib import Path

import torch
import warp as wp

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.avatar.drive import drive_frame, window_indices, window_position
from monocloth_warp.avatar.io import load_avatar, load_body_of
from monocloth_warp.body import load_body_model
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.viewer import motion_sequences, require_viser, start_server
from monocloth_warp.viewer.avatar_view import AvatarViewer
from monocloth_warp.viewer.frames import FramePoser, Sequence
from monocloth_warp.viewer.splats import splat_frame

MOTION = "builtin:walk"


LIKE = {  # the fresh avatar's config and the top of its cloth band (metres, the template's y)
    "upsampled": (AvatarConfig(), 0.1),
    "paper": (AvatarConfig(isotropic=True, learn_opacity=False), 0.3),
}


def fresh_avatar(like: str = "upsampled", device: str = "cpu"):
    body = load_body_model("anny")
    torch.manual_seed(0)
    config, top = LIKE[like]
    avatar = GaussianAvatar(template_from_body(body, upsampled=True), config)
    y = avatar.t_verts[:, 1]
    avatar.set_cloth((y < top) & (y > -0.7) & (avatar.t_parts == 0))
    info = {"window_seconds": 0.2, "closim": True, "pose_smoothing": 0.0, "body": {"model": "anny", "options": {}}}
    if device != "cpu":
        avatar, body = avatar.to(device), load_body_model("anny", device=device)
    return avatar.eval(), info, body


def cpu_agreement(avatar, body, info, frames: int) -> float:
    """On another device: the largest difference between its posed splat means and the CPU's over the
    first ``frames`` frames (metres), the same avatar and motion posed on both."""
    cpu_avatar, cpu_body = copy.deepcopy(avatar).to("cpu"), load_body_model("anny")  # Module.to moves in place
    posers = []
    for a, b in ((avatar, body), (cpu_avatar, cpu_body)):
        seq = motion_sequences(b, [MOTION])[MOTION]()
        seq = Sequence(seq.name, seq.poses[:frames], seq.transl[:frames], seq.fps)
        posers.append(FramePoser(a, b, seq, info["window_seconds"], info["closim"]))
    worst = 0.0
    for t in range(frames):
        got, want = (p.gaussians(t).means.cpu() for p in posers)
        worst = max(worst, float((got - want).abs().max()))
    return worst


def drain(url: str, stop: threading.Event, received: list[float]) -> None:
    """Read every websocket frame the server sends, noting when each arrived."""
    import viser
    import websockets.sync.client

    protocol = f"viser-v{viser.__version__}"
    with websockets.sync.client.connect(url, subprotocols=[protocol], max_size=None) as ws:
        while not stop.is_set():
            try:
                raw = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if len(raw) > 100_000:  # a frame that carries splat buffers (the others are GUI updates)
                received.append(time.perf_counter())


def old_frame(poser: FramePoser, features: torch.Tensor, t: int):
    """Frame ``t`` as the viewer posed it before :class:`SequenceDriver`: ``drive_frame`` on its window,
    then the splats packed from its quaternions."""
    seq = poser.sequence
    window = window_indices(t, poser.half_width, seq.num_frames)
    with torch.no_grad():
        driven = drive_frame(
            poser.avatar, poser.body, seq.poses[window], seq.poses[t : t + 1], seq.transl[t : t + 1],
            window_position(window, t), use_closim=poser.use_closim, features=features,
            garment=poser.garment(t), window_transl=seq.transl[window],
        )  # fmt: skip
        joints = poser.body.joints(seq.poses[t : t + 1], transl=seq.transl[t : t + 1])[0]
        return splat_frame(driven.gaussians, poser.groups, joints)


def uncached_posing(avatar, body, info, frames: int, old_frames: int) -> dict:
    """Frames per second of the old and the new posing, one frame after another (module docstring)."""
    sequence = motion_sequences(body, [MOTION])[MOTION]()
    sequence = Sequence(sequence.name, sequence.poses[:frames], sequence.transl[:frames], sequence.fps)
    poser = FramePoser(avatar, body, sequence, info["window_seconds"], info["closim"])
    start = time.perf_counter()
    poser(0)
    first = time.perf_counter() - start
    with torch.no_grad():
        features = avatar.canonical_features()

    def timed(pose, ts) -> tuple[list[float], list[float]]:
        """Each frame's wall seconds and this thread's CPU seconds (the share of a core the machine's
        other jobs left it shows as their ratio)."""
        wall, cpu = [], []
        for t in ts:
            start, start_cpu = time.perf_counter(), time.thread_time()
            pose(t)
            wall.append(time.perf_counter() - start)
            cpu.append(time.thread_time() - start_cpu)
        return wall, cpu

    def old(t):
        return old_frame(poser, features, t)

    half = old_frames // 2
    old_wall, old_cpu = timed(old, range(1, 1 + half))
    wall, cpu = timed(poser, range(1, frames))
    more_wall, more_cpu = timed(old, range(1 + half, 1 + old_frames))
    old_wall, old_cpu = old_wall + more_wall, old_cpu + more_cpu
    return {
        "old_frames_per_s": len(old_wall) / sum(old_wall),
        "old_frames_per_cpu_s": len(old_cpu) / sum(old_cpu),
        "new_frames_per_s": len(wall) / sum(wall),
        "new_frames_per_cpu_s": len(cpu) / sum(cpu),
        "new_median_frame_ms": 1e3 * statistics.median(wall),
        "new_first_frame_s": first,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--avatar", type=Path, help="an avatar file (default: a fresh upsampled avatar)")
    parser.add_argument("--like", choices=tuple(LIKE), default="upsampled", help="the fresh avatar's kind")
    parser.add_argument("--frames", type=int, default=30, help="frames of the motion on the timeline")
    parser.add_argument("--old-frames", type=int, default=4, help="frames posed the old way (slow)")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to step the timeline")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--device", default="cpu", help="where the avatar is posed (cpu, cuda)")
    parser.add_argument(
        "--posing-only",
        action="store_true",
        help="time the posing alone (no viser server, no viewer extra)",
    )
    parser.add_argument("--json", type=Path, default=Path("runs/bench_viewer.json"))
    args = parser.parse_args()
    if not args.posing_only:
        require_viser()
    torch.set_num_threads(args.threads)
    wp.config.log_level = wp.LOG_WARNING
    if args.avatar is not None:
        avatar, info = load_avatar(args.avatar, device=args.device)
        avatar, body = avatar.eval(), load_body_of(info, device=args.device)
    else:
        avatar, info, body = fresh_avatar(args.like, args.device)
    uncached = uncached_posing(avatar, body, info, args.frames, args.old_frames)
    if args.device != "cpu":
        uncached["max_mean_difference_to_cpu_m"] = cpu_agreement(avatar, body, info, min(args.frames, 8))
    if args.posing_only:
        return report(args, avatar, uncached)
    server = start_server("127.0.0.1", 0)
    start = time.perf_counter()
    viewer = AvatarViewer(server, avatar, body, info, motions=motion_sequences(body, [MOTION]), max_frames=args.frames)
    for t in range(args.frames):
        if viewer.cache.wait(t, timeout=600) is None:
            raise SystemExit(f"frame {t} was not posed: {viewer.cache.error}")
    cache_seconds = time.perf_counter() - start

    stop, received = threading.Event(), []
    client = threading.Thread(target=drain, args=(f"ws://127.0.0.1:{server.get_port()}", stop, received))
    client.start()
    time.sleep(2.0)  # the client's backlog (the scene as it stands) arrives first
    received.clear()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        viewer.gui_frame.value = (viewer.frame + 1) % args.frames
        steps += 1
    elapsed = time.perf_counter() - start
    time.sleep(1.0)
    stop.set()
    client.join()
    arrived = [t for t in received if t <= start + elapsed]
    viewer.close()
    server.stop()

    served = {
        "cache_seconds": cache_seconds,
        "timeline_updates_per_s": steps / elapsed,
        "client_updates_per_s": len(arrived) / elapsed,
    }
    return report(args, avatar, uncached, served)


def report(args, avatar, uncached: dict, served: dict | None = None) -> int:
    """Print the table and write the JSON (``served``: the viewer's rates, None with ``--posing-only``)."""
    result = {
        "workload": {"gaussians": avatar.num_gaussians, "cloth": int(avatar.cloth.sum()), "motion": MOTION,
                     "frames": args.frames, "seconds": args.seconds,
                     "avatar": str(args.avatar or f"fresh, like {args.like}")},
        "device": {"device": args.device, "cpu": platform.processor() or platform.machine(), "threads": args.threads,
                   "gpu": torch.cuda.get_device_name() if args.device.startswith("cuda") else None,
                   "torch": torch.__version__, "warp": wp.__version__, "load_average": os.getloadavg()},
        **uncached,
        **(served or {}),
    }  # fmt: skip
    print(
        f"{avatar.num_gaussians} Gaussians, {args.frames} frames of {MOTION}, {args.device}, {args.threads} thread(s)"
    )
    u = uncached
    speed_up = u["new_frames_per_s"] / u["old_frames_per_s"]
    head = (
        "| posing frames/s, old | new | speed-up | per CPU-second, old | new | new: median frame ms | first frame s |"
    )
    row = (
        f"| {u['old_frames_per_s']:.2f} | {u['new_frames_per_s']:.2f} | {speed_up:.1f}× "
        f"| {u['old_frames_per_cpu_s']:.2f} | {u['new_frames_per_cpu_s']:.2f} | {u['new_median_frame_ms']:.1f} "
        f"| {u['new_first_frame_s']:.2f} |"
    )
    if served is not None:
        head += " viewer: all frames cached s | timeline updates/s | received by the client/s |"
        row += (
            f" {served['cache_seconds']:.1f} | {served['timeline_updates_per_s']:.1f} "
            f"| {served['client_updates_per_s']:.1f} |"
        )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    print(row)
    if "max_mean_difference_to_cpu_m" in u:
        print(f"largest difference of the posed means to the CPU's: {u['max_mean_difference_to_cpu_m']:.2e} m")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.json, json.dumps(result, indent=2).encode())
    print(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
