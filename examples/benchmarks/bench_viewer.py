"""Benchmark the viewer's timeline: how fast the posed splats of an avatar update in the browser.

The avatar (an avatar file, or by default a fresh upsampled Anny avatar of 54,848 Gaussians with a
garment on the lower body: timings do not depend on fitted values) is served by
:class:`~monocloth_warp.viewer.avatar_view.AvatarViewer` on a free port with a built-in motion on the
timeline, and a websocket client connected that reads everything the server sends. Measured in one run:

* posing: frames per second of the cache's worker (CloSim + LBS + shading, then the covariances and
  the packing into viser's buffers), once per frame; one frame's drive and packing timed apart;
* timeline: updates per second of stepping the timeline over cached frames (the frame slider moved,
  as a browser or the play button moves it: every part's buffer and the skeleton handed to viser),
  and the updates per second the client received over the same seconds.

    python examples/benchmarks/bench_viewer.py [--avatar PATH] [--frames 30] [--seconds 5] [--json PATH]

Needs the viewer extra (pip install -e '.[viewer]'). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import threading
import time
from pathlib import Path

import torch
import warp as wp

from monocloth_warp.avatar import AvatarConfig, GaussianAvatar, template_from_body
from monocloth_warp.avatar.io import load_avatar, load_body_of
from monocloth_warp.body import load_body_model
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.viewer import motion_sequences, require_viser, start_server
from monocloth_warp.viewer.avatar_view import AvatarViewer
from monocloth_warp.viewer.splats import splat_frame

MOTION = "builtin:walk"


def fresh_avatar():
    body = load_body_model("anny")
    torch.manual_seed(0)
    avatar = GaussianAvatar(template_from_body(body, upsampled=True), AvatarConfig())
    y = avatar.t_verts[:, 1]
    avatar.set_cloth((y < 0.1) & (y > -0.7) & (avatar.t_parts == 0))
    info = {"window_seconds": 0.2, "closim": True, "pose_smoothing": 0.0, "body": {"model": "anny", "options": {}}}
    return avatar.eval(), info, body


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--avatar", type=Path, help="an avatar file (default: a fresh upsampled avatar)")
    parser.add_argument("--frames", type=int, default=30, help="frames of the motion on the timeline")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to step the timeline")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--json", type=Path, default=Path("runs/bench_viewer.json"))
    args = parser.parse_args()
    require_viser()
    torch.set_num_threads(args.threads)
    wp.config.log_level = wp.LOG_WARNING
    if args.avatar is not None:
        avatar, info = load_avatar(args.avatar)
        avatar, body = avatar.eval(), load_body_of(info)
    else:
        avatar, info, body = fresh_avatar()
    server = start_server("127.0.0.1", 0)
    start = time.perf_counter()
    viewer = AvatarViewer(server, avatar, body, info, motions=motion_sequences(body, [MOTION]), max_frames=args.frames)
    for t in range(args.frames):
        if viewer.cache.wait(t, timeout=600) is None:
            raise SystemExit(f"frame {t} was not posed: {viewer.cache.error}")
    posing = args.frames / (time.perf_counter() - start)
    with torch.no_grad():  # one frame's share: the forward pass, then the packing for viser
        t0 = time.perf_counter()
        driven = viewer.poser.driven(0)
        t1 = time.perf_counter()
        splat_frame(driven.gaussians, viewer.poser.groups, driven.bone_transforms[0, :, :3, 3])
        drive_ms, pack_ms = 1000 * (t1 - t0), 1000 * (time.perf_counter() - t1)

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

    result = {
        "workload": {"gaussians": avatar.num_gaussians, "cloth": int(avatar.cloth.sum()), "motion": MOTION,
                     "frames": args.frames, "seconds": args.seconds, "avatar": str(args.avatar or "fresh upsampled")},
        "device": {"cpu": platform.processor() or platform.machine(), "threads": args.threads,
                   "torch": torch.__version__, "warp": wp.__version__},
        "posing_frames_per_s": posing,
        "drive_ms": drive_ms,
        "pack_ms": pack_ms,
        "timeline_updates_per_s": steps / elapsed,
        "client_updates_per_s": len(arrived) / elapsed,
    }  # fmt: skip
    print(f"{avatar.num_gaussians} Gaussians, {args.frames} frames of {MOTION}, {args.threads} torch thread(s)")
    print("| posing frames/s | of a frame: drive ms | pack ms | timeline updates/s | received by the client/s |")
    print("|---|---|---|---|---|")
    print(f"| {posing:.2f} | {drive_ms:.0f} | {pack_ms:.0f} | {steps / elapsed:.1f} | {len(arrived) / elapsed:.1f} |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.json, json.dumps(result, indent=2).encode())
    print(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
