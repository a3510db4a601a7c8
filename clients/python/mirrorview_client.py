#!/usr/bin/env python3
"""A Python display client for mirrorview: saves (or shows) frames of a view and prints their
metadata and latency.

Usage:
    python clients/python/mirrorview_client.py --server 127.0.0.1:50051 --view auto --frames 30 --out frames/
    python clients/python/mirrorview_client.py --view blindspot-left --show     # needs opencv-python
    python clients/python/mirrorview_client.py --encoding h264 --frames 90 --out frames/   # needs av

Needs grpcio and grpcio-tools (pip). The gRPC stubs are generated from proto/ at start-up
(grpc_tools.protoc into a temporary folder), so they always match the server's contract.

With --encoding h264 the frames are H.264 access units (Annex B), decoded with PyAV (pip `av`,
which ships FFmpeg's decoder); each line then also gives the decoded size and the latency from
capture to the decoded picture. --out DIR then holds stream.h264 (the access units as received:
`ffplay DIR/stream.h264`) and no per-frame files. The server starts each client at an IDR and,
after frames the client missed, resumes it at the next IDR, so every access unit decodes.
"""

import argparse
import atexit
import importlib
import os
import shutil
import sys
import tempfile
import time

import grpc

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PROTO_DIR = os.path.join(ROOT, "proto")


def load_stubs():
    """Generates mirrorview/v1/mirrorview_pb2{,_grpc}.py from proto/ and imports them."""
    from grpc_tools import protoc

    out = tempfile.mkdtemp(prefix="mirrorview-stubs-")
    # Imported once, the modules no longer need their files: the folder goes when Python exits.
    atexit.register(shutil.rmtree, out, True)
    rc = protoc.main([
        "grpc_tools.protoc", f"-I{PROTO_DIR}", f"--python_out={out}", f"--grpc_python_out={out}",
        os.path.join(PROTO_DIR, "mirrorview", "v1", "mirrorview.proto"),
    ])
    if rc != 0:
        raise RuntimeError(f"protoc failed ({rc})")
    for d in ("mirrorview", os.path.join("mirrorview", "v1")):
        open(os.path.join(out, d, "__init__.py"), "a").close()
    sys.path.insert(0, out)
    pb2 = importlib.import_module("mirrorview.v1.mirrorview_pb2")
    grpc_mod = importlib.import_module("mirrorview.v1.mirrorview_pb2_grpc")
    return pb2, grpc_mod


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--view", default="auto")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", help="directory for frame_00000.jpg, ...")
    ap.add_argument("--show", action="store_true", help="display the frames (opencv-python)")
    ap.add_argument("--quality", type=int, default=0, help="JPEG quality 1..100 (0: the server's)")
    ap.add_argument("--encoding", choices=["jpeg", "h264"], default="jpeg")
    a = ap.parse_args(argv)
    if not a.out and not a.show:
        ap.error("give --out DIR or --show")
    pb2, pb2_grpc = load_stubs()
    # A small HTTP/2 window: a slow display skips to the latest frame.
    channel = grpc.insecure_channel(a.server, options=[
        ("grpc.max_receive_message_length", 64 << 20),
        ("grpc.http2.lookahead_bytes", 256 * 1024),
    ])
    stub = pb2_grpc.MirrorviewStub(channel)
    views = stub.ListViews(pb2.ListViewsRequest(), timeout=10)
    print("views:", ", ".join(f"{v.name} ({v.kind} {v.width}x{v.height})" for v in views.views),
          "| default:", views.default_view, flush=True)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
    h264 = a.encoding == "h264"
    if h264:
        import av  # PyAV: FFmpeg's H.264 decoder

        decoder = av.CodecContext.create("h264", "r")
        # One thread: frame threading would hold pictures back (latency), slices gain little.
        decoder.thread_count = 1
        stream_file = open(os.path.join(a.out, "stream.h264"), "wb") if a.out else None
    encoding = pb2.ENCODING_H264 if h264 else pb2.ENCODING_JPEG
    req = pb2.StreamFramesRequest(view=a.view, encoding=encoding, jpeg_quality=0 if h264 else a.quality)
    try:
        for k, f in enumerate(stub.StreamFrames(req)):
            latency_ms = (time.time_ns() - f.capture_unix_ns) / 1e6
            # Anything but LIVE is a generated "NO SIGNAL" frame: never present it as the live view.
            signal = pb2.Signal.Name(f.signal).removeprefix("SIGNAL_").lower()
            line = (f"frame {k} seq={f.sequence} view={f.view} reason={f.reason} signal={signal} {f.width}x{f.height} "
                    f"bytes={len(f.data)} keyframe={f.keyframe} missed={f.missed} latency_ms={latency_ms:.2f}")
            img = None
            if h264:
                if stream_file:
                    stream_file.write(f.data)
                # One access unit in, one picture out (no B-frames: nothing is held back).
                pictures = decoder.decode(av.Packet(f.data))
                decoded_ms = (time.time_ns() - f.capture_unix_ns) / 1e6
                if len(pictures) != 1:
                    print(f"error: frame {k} (seq {f.sequence}) gave {len(pictures)} pictures", file=sys.stderr)
                    return 3
                pic = pictures[0]
                line += f" decoded={pic.width}x{pic.height} decoded_latency_ms={decoded_ms:.2f}"
                if a.show:
                    img = pic.to_ndarray(format="bgr24")
            print(line, flush=True)
            if a.out and not h264:
                with open(os.path.join(a.out, f"frame_{k:05d}.jpg"), "wb") as fh:
                    fh.write(f.data)
            if a.show:
                import cv2
                import numpy as np
                if img is None:
                    img = cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_COLOR)
                cv2.imshow(f"mirrorview {a.view}", img)
                if cv2.waitKey(1) == 27:
                    break
            if k + 1 >= a.frames:
                break
    except grpc.RpcError as e:
        print(f"error: {e.code().name}: {e.details()}", file=sys.stderr)
        return 2
    finally:
        if h264 and stream_file:
            stream_file.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
