"""data_gen.dataset: datasets rendered on Ray, their manifest, resume, verify.

One embedded Ray cluster and one pool of two workers serve the module (the
`pool` fixture starts both, with no server running beforehand, and stops both
at the end); each test renders a few 16x12 frames on it. Names and splits need
neither Ray nor Mitsuba.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from data_gen import dataset as ds
from ssfx import frames

ROOT = Path(__file__).resolve().parent.parent
SCENES = ["crease", "thin", "mirror"]
SMALL = {"resolution": (16, 12), "spp": 4, "passes": 2, "seed": 3}
AO = {"spp": 4, "radii": (0.25, 0.5)}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _fake_families(monkeypatch, names=("interiors", "thin", "motion")):
    import types

    module = types.ModuleType("data_gen.families")
    module.FAMILIES = {n: object() for n in names}
    monkeypatch.setitem(sys.modules, "data_gen.families", module)


# -- names and splits (no Ray, no Mitsuba) ------------------------------------------


def test_split_is_a_hash_of_the_scene_name_near_80_10_10():
    names = [f"scene-{i:05d}" for i in range(6000)]
    splits = [ds.scene_split(n) for n in names]
    assert splits == [ds.scene_split(n) for n in names]  # deterministic
    for split, fraction in zip(ds.SPLITS, ds.SPLIT_FRACTIONS, strict=True):
        share = splits.count(split) / len(names)
        # 4 binomial standard deviations at n = 6000.
        assert abs(share - fraction) < 4 * (fraction * (1 - fraction) / 6000) ** 0.5
    assert set(splits) == set(ds.SPLITS)


def test_family_names_keep_scene_k_and_its_split_when_count_grows(monkeypatch):
    _fake_families(monkeypatch)
    small = ds.family_scene_names("all", 5, seed=7)
    big = ds.family_scene_names("all", 40, seed=7)
    assert len(small) == 15 and len(big) == 120
    for family in ("interiors", "thin", "motion"):
        s = [n for n in small if n.startswith(family + "-")]
        b = [n for n in big if n.startswith(family + "-")]
        assert b[:5] == s  # scene k keeps its name...
        assert len(set(b)) == 40  # ... and names never repeat
        assert all(len(n.split("-")[1]) == 5 for n in b)
    # ... and so its split: the split is the name's.
    assert [ds.scene_split(n) for n in small] == [
        ds.scene_split(n) for n in big if n in small
    ]
    assert ds.family_scene_names("thin,motion", 5, 7) == small[5:]
    assert ds.family_scene_names(["motion"], 5, 8) != small[10:]  # another seed
    with pytest.raises(ValueError, match="unknown scene family 'nope'"):
        ds.family_scene_names("thin,nope", 2, 0)
    with pytest.raises(ValueError, match="count"):
        ds.family_scene_names("all", 0, 0)
    with pytest.raises(ValueError, match="seed"):
        ds.family_scene_names("all", 2, -1)


def test_family_names_without_the_families_package_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "data_gen.families", None)
    with pytest.raises(RuntimeError, match="scene families are not available"):
        ds.family_scene_names("all", 3, 0)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
@pytest.mark.mitsuba
def test_no_ray_on_import_a_bad_address_is_one_line_and_the_default_is_local():
    """A fresh process: `import data_gen` and `data_gen.dataset` leave Ray
    unimported; a refused, a non-Ray and a malformed `address` (and a bad
    `$RAY_ADDRESS`) each give a one-line ConnectionError within seconds; then
    the default renders on a local cluster it starts and stops."""
    code = """
import socket, sys, threading, time
import data_gen, data_gen.dataset as ds
assert "ray" not in sys.modules, "import data_gen imported ray"
s = socket.socket(); s.bind(("127.0.0.1", 0)); s.listen(4)
def answer():
    while True:
        c, _ = s.accept(); c.recv(64); c.sendall(b"HTTP/1.1 400 Bad"); c.close()
threading.Thread(target=answer, daemon=True).start()
import os
for address in ("127.0.0.1:1", f"127.0.0.1:{s.getsockname()[1]}", "nonsense", None):
    if address is None:
        os.environ["RAY_ADDRESS"] = "127.0.0.1:1"
    t = time.perf_counter()
    try:
        ds.make_dataset(sys.argv[1], scenes=["crease"], resolution=(8, 6), spp=1,
                        address=address, progress=False)
    except ConnectionError as e:
        print(f"{time.perf_counter() - t:.1f}|{e}")
    else:
        print("no error")
import ray
print("initialized", ray.is_initialized())
del os.environ["RAY_ADDRESS"]
result = ds.make_dataset(sys.argv[1], scenes=["crease"], resolution=(8, 6), spp=1,
                         workers=1, progress=True)
print("made", result.ok, result.rendered, ray.is_initialized())
"""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    with __import__("tempfile").TemporaryDirectory() as tmp:
        proc = subprocess.run(
            [sys.executable, "-c", code, tmp],
            capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 6 and lines[-2] == "initialized False", proc.stdout
    # With no address and no $RAY_ADDRESS, make_dataset starts a local
    # cluster itself (no server ran before), sized to the machine: one worker
    # gets every CPU as its threads. It stops the cluster when done.
    assert lines[-1] == "made True ['crease/frame_0000'] False", proc.stdout
    from data_gen import _ray

    cpus = _ray.local_cpus()
    assert f"on 1 worker x {cpus} thread" in proc.stderr, proc.stderr
    assert "on a local Ray cluster" in proc.stderr
    assert "1/1 [" in proc.stderr and "frame/s]" in proc.stderr  # the bar
    refused, not_ray, malformed, from_env = (line.split("|", 1) for line in lines[:4])
    assert "no Ray cluster at 127.0.0.1:1: Connection refused" in refused[1]
    assert "does not answer as Ray's GCS" in not_ray[1]
    assert "bad Ray address 'nonsense'" in malformed[1]
    assert "(from $RAY_ADDRESS)" in from_env[1]
    for seconds, message in (refused, not_ray, malformed, from_env):
        assert float(seconds) < 10 and "\n" not in message
        assert "ray start --head" in message


# -- rendering on Ray -----------------------------------------------------------------


@pytest.fixture(scope="module")
def pool():
    """An embedded cluster started by the pool itself, two 1-thread workers."""
    pytest.importorskip("mitsuba")
    ray = pytest.importorskip("ray")
    from data_gen import _ray

    assert not ray.is_initialized()
    saved = os.environ.pop("RAY_ADDRESS", None)
    try:
        p = _ray.FramePool(workers=2)
    finally:
        if saved is not None:
            os.environ["RAY_ADDRESS"] = saved
    yield p
    p.close()
    assert not ray.is_initialized(), "the embedded cluster was left running"


@pytest.fixture(scope="module")
def made(pool, tmp_path_factory):
    """3 scenes x 1 frame, beauty + AO, rendered once for the module."""
    out = tmp_path_factory.mktemp("dataset") / "ds"
    result = ds.make_dataset(
        out, scenes=SCENES, refs=("beauty", "ao"), ao=AO, pool=pool, progress=False,
        **SMALL,
    )  # fmt: skip
    return out, result


def _copy(made, tmp_path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(made[0], out)
    return out


def _rows(out: Path) -> dict[str, dict]:
    return {r["path"]: r for r in ds.read_manifest(out)}


def _mtimes(out: Path) -> dict[str, int]:
    return {
        str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.glob("*/frame_*/*")
    }


@pytest.mark.mitsuba
def test_embedded_cluster_is_sized_to_the_machine(pool):
    import ray

    from data_gen import _ray

    assert pool.embedded and "local Ray cluster" in pool.describe()
    assert ray.cluster_resources()["CPU"] == _ray.local_cpus()
    pids = pool.pids()
    assert pool.threads == 1 and len(set(pids)) == 2 and os.getpid() not in pids
    # Workers at this process's priority, not Ray's default nice 15.
    assert {os.getpriority(os.PRIO_PROCESS, p) for p in pids} == {os.nice(0)}
    assert {w.info["threads"] for w in pool._workers} == {1}  # Dr.Jit's count
    assert set(pool.variants) <= {"llvm_ad_rgb", "scalar_rgb"}


@pytest.mark.mitsuba
def test_a_dataset_renders_and_its_manifest_matches_its_files(made):
    out, result = made
    assert result.ok and sorted(result.rendered) == sorted(
        f"{s}/frame_0000" for s in SCENES
    )
    rows = _rows(out)
    assert list(rows) == sorted(rows) and len(rows) == 3
    for path, row in rows.items():
        folder = out / path
        on_disk = {p.name: _sha(p) for p in folder.iterdir()}
        assert row["files"] == on_disk  # every file, hashed
        assert frames.META in on_disk and frames.GBUFFER in on_disk
        meta = frames.read_meta(folder)
        assert row["scene_hash"] == meta["scene_hash"]
        assert row["split"] == ds.scene_split(row["scene"])
        assert row["refs"] == ["beauty", "ao"] == meta["refs"]
        assert row["render_seed"] == ds.scene_render_seed(3, row["scene"])
        assert meta["seed"] == row["render_seed"] and meta["spp"] == 4
        assert row["resolution"] == [16, 12] and row["family"] is None
        assert row["bytes"] == sum(p.stat().st_size for p in folder.iterdir())
        # A frame folder like `ssfx render`'s: the readers take it as it is.
        frame = frames.read_frame(folder)
        assert frame.gbuffer.view_z.shape == (12, 16)
        assert frame.ao(0.5)[0].shape == (12, 16)
    stdout = sys.stdout
    assert ds.verify_dataset(out) == []
    assert sys.stdout is stdout  # its EXR reads (in threads) left stdout alone
    # The scenes' frames get independent noise: their render seeds differ.
    assert len({r["render_seed"] for r in rows.values()}) == 3
    assert not list(out.glob("*/.frame_*"))  # no temporary folder left


@pytest.mark.mitsuba
def test_info_and_the_frames_of_a_split(made):
    out, _ = made
    info = ds.dataset_info(out)
    assert info["frames"] == 3 and info["scenes"] == 3 and info["planned_frames"] == 3
    assert info["missing"] == [] and info["resolution"] == [16, 12]
    assert info["refs"] == ["beauty", "ao"] and info["spp"] == 4
    assert info["families"]["(none)"]["scenes"] == 3
    assert info["bytes"] == sum(r["bytes"] for r in ds.read_manifest(out))
    assert info["bytes_on_disk"] >= info["bytes"] * 0.5
    assert sum(v["scenes"] for v in info["splits"].values()) == 3
    json.dumps(info)
    text = ds.format_dataset_info(info)
    assert "3 frames of 3 scenes" in text and "16x12" in text
    every = []
    for split in ds.SPLITS:
        if info["splits"][split]["frames"] == 0:
            with pytest.raises(ValueError, match="no frame in split"):
                ds.dataset_frames(out, split)
            continue
        folders = ds.dataset_frames(out, split)
        assert folders == sorted(folders)
        assert all(ds.scene_split(f.parent.name) == split for f in folders)
        every += folders
    assert sorted(every) == ds.dataset_frames(out) and len(every) == 3
    with pytest.raises(ValueError, match="unknown split 'dev'"):
        ds.dataset_frames(out, "dev")


@pytest.mark.mitsuba
def test_verify_catches_damaged_missing_extra_and_unreadable_files(made, tmp_path):
    out = _copy(made, tmp_path)
    crease, thin, mirror = (out / f"{s}/frame_0000" for s in SCENES)
    beauty = frames.reference_path(crease, "beauty")
    data = bytearray(beauty.read_bytes())
    data[len(data) // 2] ^= 0x40
    beauty.write_bytes(bytes(data))
    (thin / "preview_depth.png").unlink()
    (thin / "notes.txt").write_text("x")
    shutil.copytree(mirror, out / "mirror/frame_0007")
    (out / "mirror/.frame_0001.tmp-abc123").mkdir()
    # An EXR that hashes as its row says but does not read (a bad render):
    ao = frames.reference_path(mirror, "ao")
    ao.write_bytes(b"not an exr")
    rows = _rows(out)
    rows["mirror/frame_0000"]["files"][ao.name] = _sha(ao)
    ds._write_manifest(out, rows)
    problems = ds.verify_dataset(out)
    expected = [
        "crease/frame_0000/ref_beauty.exr: sha256",
        "thin/frame_0000/preview_depth.png: missing",
        "thin/frame_0000/notes.txt: extra file",
        "mirror/frame_0007: frame folder not in the manifest",
        "mirror/.frame_0001.tmp-abc123: leftover temporary folder",
        "mirror/frame_0000/ref_ao.exr: unreadable EXR",
    ]
    for fragment in expected:
        assert sum(fragment in p for p in problems) == 1, (fragment, problems)
    assert len(problems) == len(expected), problems
    shutil.rmtree(crease)
    assert "crease/frame_0000: missing frame folder" in ds.verify_dataset(out)


@pytest.mark.mitsuba
def test_resume_skips_intact_frames_and_renders_damaged_ones(made, pool, tmp_path):
    out = _copy(made, tmp_path)
    before = _mtimes(out)
    again = ds.make_dataset(
        out, scenes=SCENES, refs=("beauty", "ao"), ao=AO, pool=pool, progress=False,
        **SMALL,
    )  # fmt: skip
    assert again.rendered == [] and sorted(again.skipped) == sorted(_rows(out))
    assert _mtimes(out) == before  # nothing was written
    # Damage one file: only that frame renders again, the same bits as before.
    gbuffer = out / "thin/frame_0000" / frames.GBUFFER
    good = _sha(gbuffer)
    gbuffer.write_bytes(gbuffer.read_bytes()[:-10])
    # A finished frame whose row the manifest never got (the run stopped
    # between the frame and the next rewrite) is adopted, not rendered.
    rows = _rows(out)
    lost = rows.pop("mirror/frame_0000")
    ds._write_manifest(out, rows)
    fixed = ds.make_dataset(
        out, scenes=SCENES, refs=("beauty", "ao"), ao=AO, pool=pool, progress=False,
        **SMALL,
    )  # fmt: skip
    assert fixed.rendered == ["thin/frame_0000"]
    assert fixed.adopted == ["mirror/frame_0000"]
    assert _sha(gbuffer) == good
    assert _rows(out)["mirror/frame_0000"]["files"] == lost["files"]
    after = _mtimes(out)
    assert {k for k in after if after[k] != before[k]} == {
        k for k in after if k.startswith("thin/")
    }
    assert ds.verify_dataset(out) == []


@pytest.mark.mitsuba
def test_same_seed_same_bits_and_the_split_stays_as_scenes_are_added(
    made, pool, tmp_path
):
    out = _copy(made, tmp_path)
    old = _rows(out)
    grown = ds.make_dataset(
        out, scenes=[*SCENES, "textured"], refs=("beauty", "ao"), ao=AO, pool=pool,
        progress=False, force=True, transfer=True, **SMALL,
    )  # fmt: skip
    assert sorted(grown.rendered) == sorted([*old, "textured/frame_0000"])
    new = _rows(out)
    for path, row in old.items():
        assert new[path]["split"] == row["split"]
        # force rendered everything again, through the transfer path (files
        # sent back as bytes): every EXR and PNG is bit-identical.
        for name, digest in row["files"].items():
            if name != frames.META:
                assert new[path]["files"][name] == digest, (path, name)
        meta_old = json.loads((made[0] / path / frames.META).read_text())
        meta_new = json.loads((out / path / frames.META).read_text())
        differ = {k for k in meta_old if meta_old[k] != meta_new.get(k)}
        assert differ <= {"created_utc", "render_time_s"}, differ
    assert ds.verify_dataset(out) == []
    assert ds.read_plan(out)["scenes"]["textured"] == {
        "source": "textured",
        "frames": 1,
    }


@pytest.mark.mitsuba
def test_other_settings_conflict_and_a_held_lock_refuses(made, pool, tmp_path):
    import fcntl

    out = _copy(made, tmp_path)
    with pytest.raises(ds.FrameConflictError, match="spp 4 there, 8 asked for"):
        ds.make_dataset(
            out, scenes=SCENES, refs=("beauty", "ao"), ao=AO, pool=pool,
            progress=False, **{**SMALL, "spp": 8},
        )  # fmt: skip
    with open(out / ".dataset.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        with pytest.raises(ds.DatasetLockedError, match="another `ssfx dataset make`"):
            ds.make_dataset(
                out, scenes=SCENES, refs=("beauty", "ao"), ao=AO, pool=pool,
                progress=False, **SMALL,
            )  # fmt: skip
    with pytest.raises(ValueError, match="named twice"):
        ds.make_dataset(out, scenes=["thin", "thin"], pool=pool, progress=False)


DIED = r"worker \d+ died \(Actor\w+Error; Ray restarts it\)"
#: camera_path's 8 frames, ~0.5 s each here: 3-4 frames are still to come on
#: each worker when the first one is done.
KILL = {"resolution": (96, 72), "spp": 48, "passes": 2}


def _kill_one_worker_mid_dataset(pool, out, *, retries):
    """Render camera_path's 8 frames; SIGKILL one worker once a frame is done."""
    box = {}

    def run():
        try:
            box["result"] = ds.make_dataset(
                out, scenes=["camera_path"], **KILL,
                pool=pool, progress=False, retries=retries,
            )  # fmt: skip
        except BaseException as e:  # noqa: BLE001 - re-raised below
            box["error"] = e

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 120
    while not list(out.glob("camera_path/frame_*")) and time.monotonic() < deadline:
        time.sleep(0.02)
    finished = _mtimes(out)  # the files of the frames done so far
    done = {k.split("/")[1] for k in finished}
    assert len(done) <= 4, f"{len(done)} of 8 frames done: not mid-dataset"
    victim = pool.pids(busy=True)[0]  # a worker that holds frames now
    os.kill(victim, signal.SIGKILL)
    thread.join(timeout=300)
    assert not thread.is_alive()
    if "error" in box:
        raise box["error"]
    return box["result"], victim, finished


@pytest.mark.mitsuba
def test_killing_a_worker_loses_no_finished_frame_and_the_rerun_completes(
    pool, tmp_path
):
    out = tmp_path / "killed"
    result, victim, finished = _kill_one_worker_mid_dataset(pool, out, retries=0)
    assert finished, "no frame had finished when the worker was killed"
    # Without retries the frames the dead worker held fail; the rest are kept.
    assert result.failed and all(
        re.fullmatch(DIED, e[-1]) for e in result.failed.values()
    ), result.failed
    assert not result.retried
    done = sorted(result.rendered)
    assert sorted([*done, *result.failed]) == [
        f"camera_path/frame_{i:04d}" for i in range(8)
    ]
    assert not list(out.glob("*/.frame_*"))  # no partial folder
    after_kill = _mtimes(out)
    assert {k: v for k, v in after_kill.items() if k in finished} == finished
    on_disk = sorted(f"camera_path/{p.name}" for p in out.glob("camera_path/frame_*"))
    assert on_disk == done == sorted(_rows(out))
    problems = ds.verify_dataset(out)
    assert problems and all("planned in dataset.json" in p for p in problems)
    assert "failed (the other" in result.error_summary()
    before = _mtimes(out)
    rerun = ds.make_dataset(
        out, scenes=["camera_path"], **KILL,
        pool=pool, progress=False,
    )  # fmt: skip
    assert rerun.ok and sorted(rerun.rendered) == sorted(result.failed)
    after = _mtimes(out)
    assert {k: v for k, v in after.items() if k in before} == before
    assert ds.verify_dataset(out) == []
    assert victim not in pool.pids()  # Ray restarted the worker: a new process


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
@pytest.mark.mitsuba
def test_a_killed_worker_s_frames_are_retried_in_the_same_run(pool, tmp_path):
    out = tmp_path / "retried"
    result, _, finished = _kill_one_worker_mid_dataset(pool, out, retries=2)
    assert finished and result.ok and len(result.rendered) == 8
    # The killed worker's frames failed once each, then rendered elsewhere.
    assert result.retried and all(
        len(e) == 1 and re.fullmatch(DIED, e[0]) for e in result.retried.values()
    ), result.retried
    assert ds.verify_dataset(out) == []


@pytest.mark.mitsuba
@pytest.mark.slow
def test_an_existing_cluster_is_used_unchanged(tmp_path):
    """`ray start --head`, then `address=` (and `$RAY_ADDRESS`) use it; the
    cluster keeps running afterwards."""
    pytest.importorskip("ray")
    from data_gen import _ray

    exe = Path(sys.executable).with_name("ray")
    port = 6390 + os.getpid() % 500
    # Ray 2.60 clusters want a token (`ray start` made one in ~/.ray): the
    # drivers say so with RAY_AUTH_MODE=token.
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "token"}
    env.pop("RAY_ADDRESS", None)
    # --block keeps `ray start` in the foreground: its process group is the
    # cluster, stopped below by that group's id (never `ray stop`, which
    # stops every Ray cluster on the machine).
    head = subprocess.Popen(
        [exe, "start", "--head", f"--port={port}", "--num-cpus=2",
         "--include-dashboard=false", "--disable-usage-stats", "--block"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                _ray.check_address(f"127.0.0.1:{port}")
                break
            except ConnectionError:
                assert time.monotonic() < deadline and head.poll() is None
                time.sleep(0.5)
        code = (
            "import sys, ray; from data_gen import dataset as ds;"
            "r = ds.make_dataset(sys.argv[1], scenes=['crease'], resolution=(8, 6),"
            " spp=1, workers=1, progress=False, address=sys.argv[2] or None);"
            "print(r.ok, r.workers)"
        )
        for i, (address, extra) in enumerate(
            ((f"127.0.0.1:{port}", {}), ("", {"RAY_ADDRESS": f"127.0.0.1:{port}"}))
        ):
            proc = subprocess.run(
                [sys.executable, "-c", code, str(tmp_path / f"d{i}"), address],
                capture_output=True, text=True, env={**env, **extra}, timeout=300,
            )  # fmt: skip
            assert proc.returncode == 0, proc.stderr[-2000:]
            assert proc.stdout.startswith("True 1 worker"), proc.stdout
            assert "on the Ray cluster" in proc.stdout
            assert ds.verify_dataset(tmp_path / f"d{i}") == []
        # The cluster is still there: the driver only disconnected.
        _ray.check_address(f"127.0.0.1:{port}")
        assert head.poll() is None
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=60)


# -- the command line ------------------------------------------------------------------


def _cli(*argv: str) -> tuple[int, str, str]:
    import contextlib
    import io

    from ssfx._cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.mitsuba
@pytest.mark.slow  # ~45 s; the default suite renders datasets through the API
def test_cli_makes_a_family_dataset_on_its_own_local_cluster(tmp_path):
    """`ssfx dataset make --families` as a user runs it: a fresh process that
    starts (and stops) its own Ray cluster; then `info` and `verify` agree."""
    pytest.importorskip("ray")
    out = tmp_path / "ds"
    argv = [
        sys.executable, "-m", "ssfx", "dataset", "make", "--families",
        "interiors,motion", "--count", "1", "--seed", "5", "--res", "16x12",
        "--spp", "2", "--passes", "2", "--frames", "2", "--refs", "beauty,ao",
        "--ao-radius", "0.5", "--ao-spp", "4", "--quiet", "--out", str(out),
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    run = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "4 frames (4 rendered" in run.stdout
    names = ds.family_scene_names("interiors,motion", count=1, seed=5)
    rows = _rows(out)
    assert sorted(rows) == sorted(f"{n}/frame_{i:04d}" for n in names for i in (0, 1))
    for row in rows.values():
        family, seed = row["scene"].rsplit("-", 1)
        assert row["family"] == family and row["scene_seed"] == int(seed)
        assert row["split"] == ds.scene_split(row["scene"])
    rc, text, _ = _cli("dataset", "info", str(out), "--json")
    info = json.loads(text)
    assert (
        rc == 0
        and info["frames"] == 4
        and set(info["families"])
        == {
            "interiors",
            "motion",
        }
    )
    assert info["ao"]["radii"] == [0.5]
    rc, text, _ = _cli("dataset", "verify", str(out))
    assert rc == 0 and "4 frames, every file matches" in text
    # The same command again renders nothing.
    run = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0 and "0 rendered, 4 already there" in run.stdout


@pytest.mark.mitsuba
def test_cli_info_and_verify_report_damage_in_one_line_each(made, tmp_path):
    out = _copy(made, tmp_path)
    rc, text, _ = _cli("dataset", "info", str(out))
    assert rc == 0 and "3 frames of 3 scenes" in text
    (out / "thin/frame_0000" / frames.GBUFFER).write_bytes(b"not an exr")
    rc, text, err = _cli("dataset", "verify", str(out))
    assert rc == 1 and "thin/frame_0000/gbuffer.exr: sha256" in text
    assert "1 problem(s)" in err
    rc, _, err = _cli("dataset", "info", str(tmp_path))
    assert rc == 1 and "is not a dataset" in err and err.count("\n") == 1


def test_cli_dataset_usage_errors_name_the_argument(tmp_path):
    pytest.importorskip("data_gen.families")
    cases = [
        (["dataset"], "name a subcommand"),
        (["dataset", "make", "--out", str(tmp_path)], "one of the arguments"),
        (
            ["dataset", "make", "--scenes", "crease", "--count", "2", "--out", "x"],
            "--count needs --families",
        ),
        (
            ["dataset", "make", "--families", "castles", "--out", str(tmp_path)],
            "unknown scene family 'castles'",
        ),
        (
            ["dataset", "make", "--scenes", "crease", "--ao-spp", "8", "--out", "x"],
            "--refs has no ao",
        ),
    ]
    for argv, message in cases:
        rc, _, err = _cli(*argv)
        assert rc == 2 and message in err, (argv, err)
    assert not any(tmp_path.iterdir())  # nothing written
