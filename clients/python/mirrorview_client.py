#!/usr/bin/env python3
"""A Python display client for mirrorview: saves (or shows) frames of a view and prints their
metadata and latency.

Usage:
    python clients/python/mirrorview_client.py --server 127.0.0.1:50051 --view auto --frames 30 --out frames/
    python clients/python/mirrorview_client.py --view blindspot-left --show     # needs opencv-python

Needs grpcio and grpcio-tools (pip). The gRPC stubs are generated from proto/ at start-up
(grpc_tools.protoc into a temporary folder), so they always match the server's contract.
"""

import argparse
import importlib
import os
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
    ap.add_argument("--quality", type=int, default=0)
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
    req = pb2.StreamFramesRequest(view=a.view, encoding=pb2.ENCODING_JPEG, jpeg_quality=a.quality)
    try:
        for k, f in enumerate(stub.StreamFrames(req)):
            latency_ms = (time.time_ns() - f.capture_unix_ns) / 1e6
            # Anything but LIVE is a generated "NO SIGNAL" frame: never present it as the live view.
            signal = pb2.Signal.Name(f.signal).removeprefix("SIGNAL_").lower()
            print(f"frame {k} seq={f.sequence} view={f.view} reason={f.reason} signal={signal} {f.width}x{f.height} "
                  f"bytes={len(f.data)} missed={f.missed} latency_ms={latency_ms:.2f}", flush=True)
            if a.out:
                with open(os.path.join(a.out, f"frame_{k:05d}.jpg"), "wb") as fh:
                    fh.write(f.data)
            if a.show:
                import cv2
                import numpy as np
                img = cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_COLOR)
                cv2.imshow(f"mirrorview {a.view}", img)
                if cv2.waitKey(1) == 27:
                    break
            if k + 1 >= a.frames:
                break
    except grpc.RpcError as e:
        print(f"error: {e.code().name}: {e.details()}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
