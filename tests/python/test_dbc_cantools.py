"""Our DBC decoder (`mirrorview can decode`) against cantools on randomized frames: the shipped
example DBC (every signal kind it uses: Intel/Motorola, signed, factor/offset, value tables,
multiplexing) and a randomly generated DBC (random layouts of every kind, 1–64 bits, classic and
a 64-byte CAN FD message).

Raw values must agree exactly. Physical values are raw·factor + offset in IEEE doubles on both
sides; they are compared to 1e-9 relative only because the factor goes through DBC text (decimal)
on both sides, parsed by two parsers."""

import json
import os
import random
import subprocess

import cantools
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.environ.get("MIRRORVIEW_BIN", os.path.join(ROOT, "target", "debug", "mirrorview"))


def ours(dbc_path, lines):
    out = subprocess.run([BIN, "can", "decode", "--dbc", dbc_path], input="\n".join(lines) + "\n",
                         capture_output=True, text=True, check=True).stdout
    return [json.loads(l) for l in out.splitlines()]


def candump_line(msg_id, data, extended, fd):
    ident = f"{msg_id:08X}" if extended else f"{msg_id:03X}"
    sep = "##0" if fd else "#"
    return f"(1.000000) vcan0 {ident}{sep}{data.hex().upper()}"


def compare(db, dbc_path, frames):
    lines = [candump_line(fid, data, ext, fd) for fid, data, ext, fd in frames]
    got = ours(dbc_path, lines)
    assert len(got) == len(frames)
    checked = 0
    for (fid, data, ext, fd), g in zip(frames, got):
        m = db.get_message_by_frame_id(fid)
        mine = {s["name"]: s for s in g["signals"]}
        try:
            raw = m.decode(data, decode_choices=False, scaling=False)
        except cantools.database.errors.DecodeError as e:
            # A multiplexor value no signal is defined for: cantools refuses the frame; we decode
            # what does not depend on the multiplexor (the switch itself and plain signals).
            assert "multiplexer id" in str(e), e
            plain = {s.name for s in m.signals if s.multiplexer_ids is None}
            assert set(mine) == plain, f"{m.name} {data.hex()}: {sorted(mine)} vs {sorted(plain)}"
            continue
        phys = m.decode(data, decode_choices=False, scaling=True)
        labels = m.decode(data, decode_choices=True, scaling=True)
        assert set(mine) == set(raw), f"{m.name} {data.hex()}: signals {sorted(mine)} vs cantools {sorted(raw)}"
        for name, r in raw.items():
            assert mine[name]["raw"] == r, f"{m.name}.{name} {data.hex()}: raw {mine[name]['raw']} vs {r}"
            p = phys[name]
            assert mine[name]["physical"] == pytest.approx(p, rel=1e-9, abs=1e-12), f"{m.name}.{name}"
            lab = labels[name]
            want = None if isinstance(lab, (int, float)) else str(lab)
            assert mine[name]["label"] == want, f"{m.name}.{name}: label {mine[name]['label']} vs {want}"
            checked += 1
    return checked


def test_example_dbc_matches_cantools():
    path = os.path.join(ROOT, "deploy", "can", "body.dbc")
    db = cantools.database.load_file(path)
    rng = random.Random(7)
    frames = []
    for _ in range(600):
        m = rng.choice(db.messages)
        data = bytes(rng.randrange(256) for _ in range(m.length))
        frames.append((m.frame_id, data, m.is_extended_frame, False))
    assert compare(db, path, frames) > 2000


def motorola_bits(start, size):
    bits, pos = [], start
    for _ in range(size):
        bits.append(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return bits


def random_dbc(rng):
    """DBC text with random messages and non-overlapping signals of every kind (cantools lays a
    message out as one bit pattern, so signals must not share bits, except across multiplexor
    values)."""
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: N", ""]
    vals = []
    specs = [(0x100 + k, rng.randrange(1, 9), False) for k in range(12)] + [(0x400, 64, True)]
    for k, (mid, length, fd) in enumerate(specs):
        lines.append(f"BO_ {mid} M{k}: {length} N")
        nbits = 8 * length
        mux = k in (3, 7) and length >= 2
        plain_used = set(range(3)) if mux else set()
        if mux:
            lines.append(' SG_ MUX M : 0|3@1+ (1,0) [0|7] "" N')
        mux_used = {v: set() for v in range(3)}
        for j in range(rng.randrange(1, 8)):
            tag_v = rng.randrange(0, 3) if mux and rng.random() < 0.6 else None
            for _ in range(200):
                size = rng.randrange(1, min(64, nbits) + 1) if rng.random() < 0.3 else rng.randrange(1, min(16, nbits) + 1)
                if rng.random() < 0.5:
                    start, order = rng.randrange(0, nbits - size + 1), 1
                    bits = set(range(start, start + size))
                else:
                    start, order = rng.randrange(nbits), 0
                    b = motorola_bits(start, size)
                    if max(b) >= nbits:
                        continue
                    bits = set(b)
                taken = plain_used | (set().union(*mux_used.values()) if tag_v is None else mux_used[tag_v])
                if bits & taken:
                    continue
                break
            else:
                continue
            (plain_used if tag_v is None else mux_used[tag_v]).update(bits)
            sign = rng.choice("+-")
            factor = rng.choice(["1", "0.5", "0.01", "3", "0.125", "-2"])
            offset = rng.choice(["0", "-40", "100.5", "0.25"])
            tag = f" m{tag_v}" if tag_v is not None else ""
            lines.append(f' SG_ S{k}_{j}{tag} : {start}|{size}@{order}{sign} ({factor},{offset}) [0|0] "" N')
            if size <= 4 and sign == "+" and rng.random() < 0.5:
                vals.append(f'VAL_ {mid} S{k}_{j} 0 "ZERO" 1 "ONE" 3 "THREE" ;')
        lines.append("")
    return "\n".join(lines + vals) + "\n", specs


def test_random_dbc_every_signal_kind_matches_cantools(tmp_path):
    rng = random.Random(2026)
    text, specs = random_dbc(rng)
    path = tmp_path / "random.dbc"
    path.write_text(text)
    db = cantools.database.load_file(str(path), strict=False)
    kinds = {(s.byte_order, s.is_signed) for m in db.messages for s in m.signals}
    assert len(kinds) == 4, f"all of Intel/Motorola × signed/unsigned: {kinds}"
    assert any(s.length > 32 for m in db.messages for s in m.signals)
    frames = []
    for _ in range(2000):
        mid, length, fd = rng.choice(specs)
        data = bytes(rng.randrange(256) for _ in range(length))
        frames.append((mid, data, False, fd))
    assert compare(db, str(path), frames) > 5000


def test_wrong_lengths_are_reported_not_decoded():
    path = os.path.join(ROOT, "deploy", "can", "body.dbc")
    got = ours(path, ["(1.0) vcan0 3E8#0100000000000000", "(1.0) vcan0 3E8#01", "(1.0) vcan0 123#00"])
    assert got[0]["error"] == "8 data bytes, the DBC says 2"
    assert got[1]["error"] == "1 data bytes, the DBC says 2"
    assert got[2]["message"] is None
