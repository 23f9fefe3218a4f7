"""The reader's bounds on hostile recordings (issue 27, items 2 and 6; docs/recordings.md "Bounds").

A 53 KB MCAP holding a zstd chunk of 1.5 GiB zeros (and a 6.6 MB lz4 one) is refused by every command that reads
recordings in one line naming ``bag.max_chunk_bytes``, exit status 2, the process's peak resident memory (its own
``getrusage``, from ``os.wait4`` in a small launcher) under 300 MB; chunks that lie about their size are damaged
chunks, never a large allocation; chunks that overlap in time come out in mcap's own log-time order (the independent
reference) or are refused past the bound.
"""

from __future__ import annotations

import subprocess
import sys
import tracemalloc
from pathlib import Path

import pytest
from mcap.reader import SeekingReader
from mcap.records import Message
from mcap_craft import GIB, ChunkSpec, chunk_of, mcap_file, tip_message, zeros_chunk

from softarm_ros import contract
from softarm_ros.bag import BagReader, BagWriter, info, repair
from softarm_ros.bag.chunks import ReadLimits, default_limits
from softarm_ros.errors import BagReadError
from softarm_ros.messages import QosProfile, encode
from softarm_ros.messages import builders as M

BIN = Path(sys.executable).parent
SOFTARM = str(BIN / "softarm")
REPLAY = str(Path(sys.prefix) / "lib" / "softarm_ros" / "replay")
PEAK_MB = 300  # acceptance 2 of issue 27
BOMB = int(1.5 * GIB)
MIB = 1024**2


@pytest.fixture(scope="module")
def bombs(tmp_path_factory) -> dict[str, Path]:
    """The issue's bombs: one chunk of 1.5 GiB zeros, its record and frame stating so; indexed and not."""
    d = tmp_path_factory.mktemp("bombs")
    out = {}
    for comp in ("zstd", "lz4"):
        chunk = zeros_chunk(BOMB, comp)
        for indexed in (True, False):
            path = d / f"bomb_{comp}{'' if indexed else '_unindexed'}.mcap"
            path.write_bytes(mcap_file([chunk], indexed=indexed))
            out[path.stem.removeprefix("bomb_")] = path
    assert out["zstd"].stat().st_size < 60_000  # as in the issue: 53 KB
    return out


# Linux keeps a process's peak resident memory across exec, and a child forked from this (large) test process starts
# with its parent's: the command is started from a small launcher, whose child's peak is the command's own.
_LAUNCHER = """
import os, subprocess, sys
proc = subprocess.Popen(sys.argv[2:])
_, status, usage = os.wait4(proc.pid, 0)
proc.returncode = 0
with open(sys.argv[1], "w") as f:
    f.write(f"{os.waitstatus_to_exitcode(status)} {usage.ru_maxrss}")
"""


def run_measured(argv: list[str], tmp_path: Path, env: dict[str, str] | None = None) -> tuple[int, str, str, float]:
    """Run ``argv``; return its exit status, stdout, stderr and its peak resident memory in MB (``wait4``)."""
    usage = tmp_path / "usage.txt"
    r = subprocess.run(
        [sys.executable, "-c", _LAUNCHER, str(usage), *argv],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        cwd=tmp_path,
        env=env,
        timeout=300,
    )
    code, maxrss_kb = (int(v) for v in usage.read_text().split())
    return code, r.stdout, r.stderr, maxrss_kb / 1024


def test_the_memory_measurement_sees_what_a_command_allocates(tmp_path):
    code, _, _, peak = run_measured(
        [sys.executable, "-c", "b = bytearray(400 * 2**20); b[::4096] = b'x' * len(b[::4096])"], tmp_path
    )
    assert code == 0 and 400 < peak < 480, peak
    code, _, _, small = run_measured([sys.executable, "-c", "pass"], tmp_path)
    assert code == 0 and small < 30, small  # not this test process's own memory


def _assert_refused(code: int, out: str, err: str, peak: float, parameter: str = "bag.max_chunk_bytes") -> None:
    assert code == 2, (code, out, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert parameter in err and "1.5 GiB" in err, err
    assert peak < PEAK_MB, f"peak resident memory {peak:.0f} MB"


# every command that reads recordings: (argv after the file's place is filled in, output file it must not write)
READERS = {
    "info": ["info", "{f}"],
    "info --json": ["info", "--json", "{f}"],
    "bag repair": ["bag", "repair", "{f}", "repaired.mcap"],
    "plot": ["plot", "{f}", "--out", "fig.png"],
    "animate": ["animate", "{f}", "--out", "run.gif", "--quiet"],
    "compare": ["compare", "{f}"],
    "calibrate": ["calibrate", "{f}", "--fit", "arm.youngs_modulus"],
    "register": ["register", "{f}"],
}


@pytest.mark.parametrize("command", sorted(READERS))
def test_zstd_bomb_is_one_line_and_bounded_memory_in_every_reader(bombs, tmp_path, command):
    argv = [SOFTARM] + [a.replace("{f}", str(bombs["zstd"])) for a in READERS[command]]
    code, out, err, peak = run_measured(argv, tmp_path)
    _assert_refused(code, out, err, peak)
    assert not any((tmp_path / name).exists() for name in ("repaired.mcap", "fig.png", "run.gif"))


@pytest.mark.parametrize("kind", ["lz4", "zstd_unindexed", "lz4_unindexed"])
@pytest.mark.parametrize("command", ["info", "bag repair"])
def test_lz4_and_unindexed_bombs_are_refused_by_info_and_repair(bombs, tmp_path, kind, command):
    argv = [SOFTARM] + [a.replace("{f}", str(bombs[kind])) for a in READERS[command]]
    code, out, err, peak = run_measured(argv, tmp_path)
    _assert_refused(code, out, err, peak)
    assert not (tmp_path / "repaired.mcap").exists()


def test_replay_node_refuses_the_bomb_in_one_line(bombs, tmp_path, ros_domain):
    code, out, err, peak = run_measured([REPLAY, str(bombs["zstd"])], tmp_path, ros_domain)
    assert code != 0 and "bag.max_chunk_bytes" in err and "Traceback" not in err, (code, out, err)
    assert len([ln for ln in err.splitlines() if "bag.max_chunk_bytes" in ln]) == 1
    assert peak < PEAK_MB, f"peak resident memory {peak:.0f} MB"


def test_the_bounds_are_parameters_of_info_and_repair(tmp_path):
    path = tmp_path / "run.mcap"
    t = contract.topic("tip_pose")
    with BagWriter(path, chunk_size=64 * 1024) as w:
        w.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
        for i in range(3000):
            w.write(t.name, encode(t.type, M.pose_stamped(i, "softarm_base", [0, 0, 0.17], [0, 0, 0, 1])), i)
    sizes = [ci.uncompressed_size for ci in SeekingReader(path.open("rb")).get_summary().chunk_indexes]
    assert len(sizes) >= 3
    small = f"bag.max_chunk_bytes={max(sizes) - 1}"
    total = f"bag.max_decompressed_bytes={sum(sizes) - 1}"
    for sets, parameter in ((small, "bag.max_chunk_bytes"), (total, "bag.max_decompressed_bytes")):
        for argv in (["info", str(path)], ["bag", "repair", str(path), str(tmp_path / "out.mcap")]):
            r = subprocess.run([SOFTARM, *argv, "--set", sets], capture_output=True, text=True, timeout=60)
            assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
            assert f"more than {parameter} = " in r.stderr and "refused before decompressing" in r.stderr
    ok = subprocess.run(
        [
            SOFTARM,
            "info",
            str(path),
            "--set",
            f"bag.max_chunk_bytes={max(sizes)}",
            "--set",
            f"bag.max_decompressed_bytes={sum(sizes)}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ok.returncode == 0 and "3000" in ok.stdout, ok.stderr
    for bad, says in (("bag.max_chunk_bytes=10", "[1024, "), ("arm.viscosity=100", "only the reader's bounds")):
        r = subprocess.run([SOFTARM, "info", str(path), "--set", bad], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and says in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr


def test_compare_reads_with_the_bounds_of_its_set_options(tmp_path):
    """compare's --set bag.* reaches its reader (it was accepted, and ignored, before)."""
    run = tmp_path / "step.mcap"
    scenario = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "open_loop_step.yaml"
    made = subprocess.run(
        [SOFTARM, "simulate", str(scenario), "--out", str(run), "--quiet"], capture_output=True, text=True, timeout=120
    )
    assert made.returncode == 0, made.stderr
    r = subprocess.run(
        [SOFTARM, "compare", str(run), "--set", "bag.max_chunk_bytes=1024"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "more than bag.max_chunk_bytes = 1024" in r.stderr


# ---- chunks that lie: damaged, and never a large allocation (measured with tracemalloc, in this process) ----
def _peak_mb(fn) -> tuple[object, float]:
    tracemalloc.start()
    try:
        result = fn()
        return result, tracemalloc.get_traced_memory()[1] / MIB
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("comp", ["zstd", "lz4"])
@pytest.mark.parametrize("content_size", [False, True], ids=["frame-silent", "frame-states-1.5GiB"])
def test_a_chunk_stating_1_mib_that_decompresses_to_1_5_gib_is_damaged(tmp_path, comp, content_size):
    good = chunk_of([tip_message(i) for i in range(20)], comp)
    liar = zeros_chunk(BOMB, comp, stated=MIB, content_size=content_size)  # the record says 1 MiB
    path = tmp_path / "liar.mcap"
    path.write_bytes(mcap_file([good, liar], indexed=True))
    bag, peak = _peak_mb(lambda: info(path))
    assert [c.index for c in bag.damaged_chunks] == [1], bag.damaged_chunks
    reason = bag.damaged_chunks[0].reason
    assert ("states 1610612736 bytes" in reason) if content_size else ("more than the 1048576 bytes" in reason)
    assert peak < 20, f"{peak:.1f} MB traced"
    with BagReader(path) as r:
        assert [m.log_time for m in r.messages()] == [10**6 * i for i in range(20)]  # the good chunk, all of it


def test_many_chunks_within_the_chunk_bound_pass_the_total_bound_and_are_refused(tmp_path):
    path = tmp_path / "many.mcap"
    path.write_bytes(mcap_file([zeros_chunk(MIB) for _ in range(5)], indexed=False))
    limits = ReadLimits(max_chunk_bytes=MIB, max_decompressed_bytes=4 * MIB)
    with pytest.raises(BagReadError, match=r"chunk 4 at byte \d+ brings the decompressed total to 5242880 bytes"):
        info(path, limits)
    assert len(info(path, ReadLimits(MIB, 5 * MIB)).damaged_chunks) == 5  # zeros are no records: damaged


# ---- chunks overlapping in time: mcap's log-time order, and a bound on what waits ----
def _overlapping(tmp_path: Path, n: int = 4, per: int = 50) -> Path:
    """Chunks whose time ranges interleave (chunk k holds messages k, k + n, k + 2n...), one out of order within."""
    chunks: list[ChunkSpec] = []
    for k in range(n):
        msgs = [tip_message(k + n * j) for j in range(per)]
        if k == 1:
            msgs.reverse()
        chunks.append(chunk_of(msgs))
    path = tmp_path / "overlap.mcap"
    path.write_bytes(mcap_file(chunks, indexed=True))
    return path


def test_overlapping_chunks_come_out_in_mcaps_log_time_order(tmp_path):
    path = _overlapping(tmp_path)
    with path.open("rb") as fh:  # the independent reference: mcap's own reader
        want = [(m.log_time, m.sequence) for _, _, m in SeekingReader(fh).iter_messages(log_time_order=True)]
    with BagReader(path) as r:
        got = [(m.log_time, m.sequence) for m in r.messages()]
        assert got == want and len(got) == 200
        assert [m.log_time for m in r.messages(start=10**6 * 20, end=10**6 * 30)] == [10**6 * t for t in range(20, 30)]


def test_overlapping_chunks_past_the_bound_are_refused_in_one_line(tmp_path):
    path = _overlapping(tmp_path)
    size = len(tip_message(0).data)
    bound = 1024 * 64  # fewer than the 200 messages at (361 + their bytes) each must wait
    assert 200 * (361 + size) > bound
    with BagReader(
        path, ReadLimits(max_chunk_bytes=bound, max_decompressed_bytes=default_limits().max_decompressed_bytes)
    ) as r:
        with pytest.raises(BagReadError, match=r"chunks overlapping in time .* more than bag.max_chunk_bytes = 65536"):
            list(r.messages())


@pytest.mark.long
def test_a_full_chunk_of_empty_messages_is_streamed_in_bounded_memory(tmp_path):
    """The worst a chunk within the default bound holds: 32 MiB of 31-byte records, read whole under 150 MB."""
    n = default_limits().max_chunk_bytes // 31
    recs = [Message(channel_id=1, sequence=i, log_time=i, publish_time=i, data=b"") for i in range(n)]
    path = tmp_path / "empty_messages.mcap"
    path.write_bytes(mcap_file([chunk_of(recs)], indexed=True))
    del recs
    script = (
        "import sys; from softarm_ros.bag import BagReader\n"
        "with BagReader(sys.argv[1]) as r: print(sum(1 for _ in r.messages()))\n"
    )
    code, out, err, peak = run_measured([sys.executable, "-c", script, str(path)], tmp_path)
    assert code == 0 and int(out) == n, err
    assert peak < 150, f"peak resident memory {peak:.0f} MB"


def test_repair_writes_nothing_for_a_refused_file(bombs, tmp_path):
    with pytest.raises(BagReadError, match="bag.max_chunk_bytes"):
        repair(bombs["zstd"], tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("where", ["header", "summary schema"])
def test_a_record_or_field_stating_more_than_the_file_allocates_nothing(tmp_path, where):
    """A 3 KB file stating 200 MB in its header record, or 100 MB of schema data in its summary: both were read at
    the stated length (a buffered read allocates it first; 190 and 98 MB traced, found by test_fuzz_bounds)."""
    data = bytearray(mcap_file([chunk_of([tip_message(i) for i in range(5)])], indexed=True))
    if where == "header":
        data[9:17] = (200_000_000).to_bytes(8, "little")
    else:
        summary_start = int.from_bytes(data[-28:-20], "little")  # the footer's first field, before the magic
        assert data[summary_start] == 0x03  # a schema record opens the summary
        at = summary_start + 9 + 2
        at += 4 + int.from_bytes(data[at : at + 4], "little")  # past the name
        at += 4 + int.from_bytes(data[at : at + 4], "little")  # past the encoding: the data's length
        data[at : at + 4] = (100_000_000).to_bytes(4, "little")
    path = tmp_path / "liar.mcap"
    path.write_bytes(bytes(data))

    def read() -> int:
        try:
            with BagReader(path) as r:
                return sum(1 for _ in r.messages())
        except BagReadError as exc:
            assert "\n" not in str(exc)
            return -1

    count, peak = _peak_mb(read)
    assert peak < 2, f"{peak:.1f} MB traced"
    assert count == (-1 if where == "header" else 5)  # a damaged summary: the file is read by scanning
