"""Damaged G-buffer files: every read gives `ExrError` or the original arrays.

Mutations (truncation, bit flips and byte sets in the header, the offset table
and the pixel data, zeroed blocks, appended garbage) of one ZIP and one
uncompressed file, from a fixed seed. They are read once in a subprocess first
(a segfault or hang there fails `test_mutations_do_not_crash_the_process` and
stops the in-process reads), then in-process, where anything but `ExrError`
or bit-identical arrays is a failure.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import textwrap
import traceback
from pathlib import Path

import jax
import numpy as np
import pytest

from ssfx import Camera, GBuffer
from ssfx.io import ExrError, exr_info, read_gbuffer, write_gbuffer

SEED = 20240611
COMPRESSIONS = ("zip", "none")
KINDS = ("truncate", "header", "table", "pixels", "zero_block", "append")
# Per file and kind; 2 files x (60 + 50 + 15 + 50 + 25 + 8) = 416 mutated files.
COUNTS = {
    "truncate": 60,
    "header": 50,
    "table": 15,
    "pixels": 50,
    "zero_block": 25,
    "append": 8,
}


def make_gbuffer() -> tuple[GBuffer, Camera]:
    """An odd-sized G-buffer with sky pixels, ids and a jittered camera."""
    camera = Camera.look_at(
        (0.5, 1.5, 3.0),
        (0.0, 0.2, 0.0),
        (0.0, 1.0, 0.0),
        fov_x_deg=55.0,
        width=9,
        height=7,
        near=0.05,
        far=50.0,
        jitter_px=(0.3125, -0.21),
    )
    rng = np.random.default_rng(SEED)
    view_z = rng.uniform(0.5, 8.0, camera.shape).astype(np.float32)
    view_z[0, :3] = np.inf
    gbuffer = GBuffer.from_view_z(
        camera,
        view_z,
        rng.normal(size=(*camera.shape, 3)),
        albedo=rng.uniform(0, 1, (*camera.shape, 3)).astype(np.float32),
        roughness=rng.uniform(0, 1, camera.shape).astype(np.float32),
        material_id=rng.integers(1, 9, camera.shape),
    )
    return gbuffer, camera


def header_layout(data: bytes) -> tuple[int, int]:
    """(end of header, end of offset table) of a single-part scanline file."""
    pos = 8
    dw = None
    compression = None
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        name = data[pos:name_end]
        type_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, type_end + 1)
        value = type_end + 5
        if name == b"dataWindow":
            dw = struct.unpack_from("<4i", data, value)
        if name == b"compression":
            compression = data[value]
        pos = value + size
    header_end = pos + 1
    lines = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32}[compression]
    height = dw[3] - dw[1] + 1
    chunks = -(-height // lines)
    return header_end, header_end + 8 * chunks


def mutations(data: bytes, kind: str, rng: np.random.Generator):
    """Yield `(label, mutated bytes)`; `rng` is consumed deterministically."""
    header_end, table_end = header_layout(data)
    n = len(data)
    count = COUNTS[kind]
    if kind == "truncate":
        # Every region: the first bytes, inside the header, the table, the data.
        lengths = sorted(
            set(
                [
                    0,
                    1,
                    4,
                    7,
                    8,
                    9,
                    header_end - 1,
                    header_end,
                    table_end - 1,
                    table_end,
                    table_end + 1,
                    n - 1,
                ]
                + rng.integers(0, n, count).tolist()
            )
        )[:count]
        for length in lengths:
            yield f"truncate to {length}/{n}", data[:length]
        return
    regions = {
        "header": (0, header_end),
        "table": (header_end, table_end),
        "pixels": (table_end, n),
    }
    for i in range(count):
        b = bytearray(data)
        if kind in regions:
            lo, hi = regions[kind]
            at = int(rng.integers(lo, hi))
            if i % 3 == 2:
                value = int(rng.integers(0, 256))
                label = f"set byte {at} to {value}"
                b[at] = value
            else:
                bit = int(rng.integers(0, 8))
                label = f"flip bit {bit} of byte {at}"
                b[at] ^= 1 << bit
        elif kind == "zero_block":
            at = int(rng.integers(0, n))
            length = int(rng.choice([4, 16, 64, 256]))
            label = f"zero {length} bytes at {at}"
            b[at : at + length] = bytes(len(b[at : at + length]))
        else:  # append
            extra = [
                bytes(16),
                b"\xff" * 100,
                rng.bytes(1000),
                data,
                b"v/1\x01" + rng.bytes(64),
                rng.bytes(7),
                bytes(4096),
                rng.bytes(3),
            ][i]
            label = f"append {len(extra)} bytes (pattern {i})"
            b += extra
        if bytes(b) != data:
            yield label, bytes(b)


def leaves(gbuffer: GBuffer, camera: Camera) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves((gbuffer, camera))] + [
        np.array(camera.shape)
    ]


def identical(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(
        x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
        for x, y in zip(a, b, strict=True)
    )


@pytest.fixture(scope="module")
def originals(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("corrupt")
    gbuffer, camera = make_gbuffer()
    return {
        c: write_gbuffer(folder / f"gbuffer_{c}.exr", gbuffer, camera, compression=c)
        for c in COMPRESSIONS
    }


def run_cases(original: Path, compression: str, kind: str, out: Path):
    """Read every mutation of `original`; return (failures, counts)."""
    data = original.read_bytes()
    reference = leaves(*read_gbuffer(original))
    rng = np.random.default_rng(
        [SEED, COMPRESSIONS.index(compression), KINDS.index(kind)]
    )
    failures, counts = [], {"ExrError": 0, "identical": 0}
    for i, (label, mutated) in enumerate(mutations(data, kind, rng)):
        path = out / f"{original.stem}_{kind}_{i}.exr"
        path.write_bytes(mutated)
        try:
            result = read_gbuffer(path)
        except ExrError as e:
            counts["ExrError"] += 1
            if path.name not in str(e):
                failures.append(f"{label}: message lacks the file name: {e}")
        except Exception:  # noqa: BLE001
            failures.append(f"{label}: {traceback.format_exc(limit=3)}")
            continue
        else:
            counts["identical"] += 1
            if not identical(leaves(*result), reference):
                failures.append(f"{label}: read without error but arrays differ")
        try:
            exr_info(path)
        except ExrError:
            pass
        except Exception:  # noqa: BLE001
            failures.append(f"{label}: exr_info: {traceback.format_exc(limit=3)}")
        path.unlink()
    return failures, counts


@pytest.fixture(scope="module")
def no_crash(originals, tmp_path_factory):
    """Read the whole mutation set once in a child process (segfault/hang guard)."""
    out = tmp_path_factory.mktemp("child")
    script = textwrap.dedent(f"""
        import importlib.util, sys
        from pathlib import Path
        spec = importlib.util.spec_from_file_location("corruption", {__file__!r})
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        total = 0
        for compression, path in {[(c, str(p)) for c, p in originals.items()]!r}:
            for kind in mod.KINDS:
                failures, counts = mod.run_cases(
                    Path(path), compression, kind, Path({str(out)!r})
                )
                total += sum(counts.values())
        print("cases", total)
    """)
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    return proc


def test_mutations_do_not_crash_the_process(no_crash):
    proc = no_crash
    assert proc.returncode == 0, (
        f"child exited with {proc.returncode} (negative: killed by signal)\n"
        f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    )
    total = int(proc.stdout.split("cases")[-1])
    assert total >= 200


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_mutated_gbuffer_reads_safely(
    no_crash, originals, tmp_path, compression, kind, capfd
):
    if no_crash.returncode != 0:
        pytest.fail("the mutation set crashed a child process: not read in-process")
    failures, counts = run_cases(originals[compression], compression, kind, tmp_path)
    assert not failures, "\n".join(failures[:20])
    if kind in ("truncate", "pixels", "zero_block") and compression == "none":
        # Lost or changed pixel data: never readable (the checksum catches what
        # OpenEXR cannot see in uncompressed data).
        assert counts["identical"] == 0, counts
    if kind == "truncate":
        assert counts["identical"] == 0, counts
    assert sum(counts.values()) >= COUNTS[kind] * 0.9
