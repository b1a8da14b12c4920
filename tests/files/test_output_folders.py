"""The output folder is never a weapon: planted symbolic links, FIFOs, stray or forged summary
and manifest files, foreign files, names the file system refuses, read-only and full file
systems, and a folder another command is writing into. Each case asserts its outcome: exit 2 with
one line naming the option and the offending path, and nothing outside the tool's own files
changed; or exit 1 naming the file for a full disk, nothing cut under a real name, no temporary
left. In-process (``cli.main``), against the cheapest command that writes (``linearize``), so
that the cases stay fast (one case runs two real commands side by side); the signals are in
tests/cli/test_faults.py.
"""

import errno
import faulthandler
import json
import os
import subprocess
import sys

import pytest
from faultlib import fault_case, leftovers, snapshot, tally_text, tmpfs, visible

from drake_ibvs import files
from drake_ibvs.cli import main

LINEARIZE = ["linearize", "paper-case2", "-q"]


@pytest.fixture(scope="module", autouse=True)
def report_tally():
    yield
    print(tally_text("output folders"))


@pytest.fixture
def no_hang():
    """A case that blocked (a FIFO opened for reading) fails after a minute, not never."""
    faulthandler.dump_traceback_later(60, exit=True, file=sys.__stderr__)
    yield
    faulthandler.cancel_dump_traceback_later()


def refused(capsys, argv, *contains) -> str:
    """``argv`` exits 2 with one line that names each of ``contains``; returns the line."""
    code = main(argv)
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("drake-ibvs: error: "), lines[0]
    for part in contains:
        assert part in lines[0], lines[0]
    return lines[0]


def linearized(out) -> None:
    assert main([*LINEARIZE, "--out", str(out)]) == 0
    assert visible(out) == {"linearization.json"}


def write_manifest(folder, files_=(), folders=(), **changes):
    data = {**files.manifest(files_, folders, "linearize"), **changes}
    (folder / files.MANIFEST_FILE).write_text(json.dumps(data))


# ---- previous runs, stray and forged summaries ---------------------------------------------------


def test_a_stray_summary_in_a_repository_root_deletes_nothing(tmp_path, capsys):
    with fault_case("stray summary: a repository root"):
        root = tmp_path / "repo"
        root.mkdir()
        (root / "README.md").write_text("# mine\n")
        (root / "pyproject.toml").write_text("[project]\n")
        (root / "summary.json").write_text(json.dumps({"files": ["README.md", "pyproject.toml"]}))
        before = snapshot(root)
        refused(capsys, [*LINEARIZE, "--out", str(root)], "--out: ", str(root / "README.md"))
        assert snapshot(root) == before


def test_files_as_a_string_deletes_nothing(tmp_path, capsys):
    with fault_case("stray summary: files as a string"):
        out = tmp_path / "o"
        out.mkdir()
        for name in "abc":
            (out / name).write_text(name)
        (out / "summary.json").write_text(json.dumps({"files": "abc"}))
        before = snapshot(out)
        refused(capsys, [*LINEARIZE, "--out", str(out)], "did not write")
        assert snapshot(out) == before


@pytest.mark.parametrize(
    "content, expected",
    [
        ({"files": ["README.md"]}, "never writes"),
        ({"files": "abc"}, "not lists of plain names"),
        ({"files": ["../outside.txt"]}, "not lists of plain names"),
        ({"folders": ["/etc"]}, "not lists of plain names"),
        ({"written_by": "someone else"}, "not a drake-ibvs manifest"),
        ({"format": 99}, "another format"),
    ],
    ids=["unknown-name", "string", "outside", "absolute-folder", "no-marker", "format"],
)
def test_a_forged_manifest_deletes_nothing(tmp_path, capsys, content, expected):
    with fault_case(f"forged manifest: {expected}"):
        out = tmp_path / "o"
        out.mkdir()
        (out / "README.md").write_text("mine")
        (tmp_path / "outside.txt").write_text("not ours")
        write_manifest(out, **content)
        before, outside = snapshot(out), (tmp_path / "outside.txt").read_text()
        refused(capsys, [*LINEARIZE, "--out", str(out)], expected)
        assert snapshot(out) == before and (tmp_path / "outside.txt").read_text() == outside


def test_a_manifest_that_is_not_json_deletes_nothing(tmp_path, capsys):
    with fault_case("forged manifest: not JSON"):
        out = tmp_path / "o"
        out.mkdir()
        (out / files.MANIFEST_FILE).write_bytes(b"\xff{not json")
        before = snapshot(out)
        refused(capsys, [*LINEARIZE, "--out", str(out)], "not a drake-ibvs manifest")
        assert snapshot(out) == before


def test_a_legacy_summary_is_refused_until_moved_and_the_next_run_replaces_its_own(
    tmp_path, capsys
):
    with fault_case("previous run: replaced"):
        out = tmp_path / "o"
        linearized(out)
        first = json.loads((out / "linearization.json").read_text())
        # The tool's own previous files are replaced; a file of yours added since is refused.
        linearized(out)
        assert json.loads((out / "linearization.json").read_text()) == first
        (out / "notes.txt").write_text("mine")
        refused(capsys, [*LINEARIZE, "--out", str(out)], str(out / "notes.txt"), "did not write")
        assert (out / "notes.txt").read_text() == "mine"
        assert (out / "linearization.json").exists()  # refused before anything was deleted


# ---- symbolic links, FIFOs, special files -------------------------------------------------------


@pytest.mark.parametrize(
    "name, listed",
    [
        (files.LOCK_FILE, False),
        (files.MANIFEST_FILE, False),
        ("linearization.json", True),
        ("sweep.csv", True),
        ("summary.json", False),
        (".linearization.partial.json", False),  # the fixed temporary name of earlier releases
        (".drake-ibvs.staging-0123456789abcdef", False),
    ],
)
def test_a_planted_symbolic_link_is_never_followed(tmp_path, capsys, name, listed):
    with fault_case(f"symbolic link: {name}"):
        out, target = tmp_path / "o", tmp_path / "precious.txt"
        target.write_text("precious\n")
        if listed:
            linearized(out)
            write_manifest(out, [name, "linearization.json"])
            (out / name).unlink(missing_ok=True)
        else:
            out.mkdir()
        (out / name).symlink_to(target)
        refused(capsys, [*LINEARIZE, "--out", str(out)], str(out / name), "symbolic link")
        assert target.read_text() == "precious\n" and (out / name).is_symlink()
        assert [p for p in leftovers(out) if not p.endswith(name)] == []


def test_a_symbolic_link_to_a_folder_listed_as_a_subfolder_is_refused(tmp_path, capsys):
    with fault_case("symbolic link: a subfolder"):
        out, elsewhere = tmp_path / "o", tmp_path / "elsewhere"
        elsewhere.mkdir()
        (elsewhere / "summary.json").write_text("{}")
        out.mkdir()
        write_manifest(out, [], ["stereo"])
        (out / "stereo").symlink_to(elsewhere, target_is_directory=True)
        before = snapshot(elsewhere)
        refused(capsys, [*LINEARIZE, "--out", str(out)], str(out / "stereo"), "symbolic link")
        assert snapshot(elsewhere) == before


@pytest.mark.parametrize(
    "name", [files.LOCK_FILE, files.MANIFEST_FILE, "linearization.json", "summary.json"]
)
def test_a_fifo_never_blocks_the_command(tmp_path, capsys, no_hang, name):
    with fault_case(f"FIFO: {name}"):
        out = tmp_path / "o"
        out.mkdir()
        if name == "linearization.json":
            write_manifest(out, [name])
        os.mkfifo(out / name)
        refused(capsys, [*LINEARIZE, "--out", str(out)], str(out / name), "FIFO")
        assert (out / name).is_fifo()


def test_a_foreign_subfolder_is_refused_and_a_stale_temporary_one_too(tmp_path, capsys):
    with fault_case("foreign entries: folders"):
        out = tmp_path / "o"
        (out / "mine").mkdir(parents=True)
        refused(capsys, [*LINEARIZE, "--out", str(out)], str(out / "mine"), "folder")
        (out / "mine").rmdir()
        (out / ".drake-ibvs.staging-00112233445566aa").mkdir()  # not the lock's record
        refused(capsys, [*LINEARIZE, "--out", str(out)], "staging")


def test_the_replay_and_the_frames_never_follow_a_link(tmp_path, capsys, no_hang):
    with fault_case("symbolic link: --meshcat-html, --save-frames"):
        target = tmp_path / "precious.html"
        target.write_text("precious")
        link = tmp_path / "view.html"
        link.symlink_to(target)
        argv = ["simulate", "paper-case1", "--set", "duration=0.05", "-q"]
        refused(
            capsys,
            [*argv, "--out", str(tmp_path / "a"), "--meshcat-html", str(link)],
            "--meshcat-html",
            "symbolic link",
        )
        os.mkfifo(tmp_path / "fifo.html")
        refused(
            capsys,
            [*argv, "--out", str(tmp_path / "a"), "--meshcat-html", str(tmp_path / "fifo.html")],
            "FIFO",
        )
        assert target.read_text() == "precious"
        frames = tmp_path / "frames"
        frames.mkdir()
        (frames / "frame_0000_left.png").symlink_to(target)
        rendered = ["simulate", "paper-experiment-rendered", "--set", "duration=0.05", "-q"]
        refused(
            capsys,
            [*rendered, "--out", str(tmp_path / "b"), "--save-frames", str(frames)],
            "--save-frames",
            "symbolic link",
        )
        assert target.read_text() == "precious"
        refused(
            capsys,
            [*argv, "--out", str(tmp_path / "c"), "--save-frames", str(tmp_path / "c")],
            "--save-frames",
        )


# ---- names the file system refuses ---------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, option",
    [
        ([*LINEARIZE, "--out", "x" * 300], "--out"),
        ([*LINEARIZE, "--out", "a\x00b"], "--out"),
        ([*LINEARIZE, "--out", ""], "--out"),
        (["linearize", "y" * 300, "-q"], "scenario"),
        (["linearize", "a\x00b", "-q"], "scenario"),
        (["simulate", "paper-case1", "--meshcat-html", "z" * 300 + ".html"], "--meshcat-html"),
        (["simulate", "paper-case1", "--meshcat-html", "a\x00.html"], "--meshcat-html"),
    ],
    ids=[
        "long-out",
        "nul-out",
        "empty-out",
        "long-scenario",
        "nul-scenario",
        "long-html",
        "nul-html",
    ],
)
def test_names_the_file_system_refuses_exit_2(tmp_path, capsys, monkeypatch, argv, option):
    with fault_case(f"refused name: {option}"):
        monkeypatch.chdir(tmp_path)
        refused(capsys, argv, option)
        assert not leftovers(tmp_path)


def test_an_output_folder_that_is_a_file_exits_2(tmp_path, capsys):
    with fault_case("refused name: a file"):
        (tmp_path / "f").write_text("mine")
        refused(capsys, [*LINEARIZE, "--out", str(tmp_path / "f")], "--out", "not a folder")
        assert (tmp_path / "f").read_text() == "mine"


# ---- read-only and full file systems ------------------------------------------------------------


def remount(directory, mode):
    subprocess.run(["mount", "-o", f"remount,{mode}", str(directory)], check=True)


def test_a_read_only_file_system_exits_2_in_one_line(tmp_path, capsys):
    with fault_case("read-only file system"), tmpfs(tmp_path / "ro") as disk:
        linearized(disk / "run")
        before = snapshot(disk)
        remount(disk, "ro")
        try:
            for out in (disk / "new", disk / "run"):
                refused(capsys, [*LINEARIZE, "--out", str(out)], "--out", "Read-only file system")
        finally:
            remount(disk, "rw")
        assert snapshot(disk) == before


@pytest.mark.parametrize(
    "argv, size",
    [
        (["linearize", "paper-case2"], "4k"),
        (
            ["sweep", "paper-case1", "--grid", "20", "--jacobians", "stereo", "--sensor", "off"],
            "32k",
        ),
        (
            ["sweep", "paper-case1", "--grid", "20", "--jacobians", "stereo", "--sensor", "off"],
            "100k",
        ),
    ],
    ids=["linearize-4k", "sweep-32k", "sweep-100k"],
)
@pytest.mark.slow
def test_a_full_disk_names_the_file_and_cuts_nothing(tmp_path, capsys, argv, size):
    with fault_case(f"full disk: {argv[0]}"), tmpfs(tmp_path / "disk", size) as disk:
        out = disk / "o"
        extra = ["--workers", "1"] if argv[0] == "sweep" else []
        code = main([*argv, *extra, "-q", "--out", str(out)])
        lines = capsys.readouterr().err.strip().splitlines()
        assert code == 1 and len(lines) == 1, lines
        assert lines[0].startswith("drake-ibvs: error: No space left on device: "), lines[0]
        assert str(out) in lines[0] and ".drake-ibvs.staging" not in lines[0], lines[0]
        assert not leftovers(disk)
        assert not out.exists()  # nothing under a real name, cut or whole: the folder it made, gone


def test_enospc_while_syncing_names_the_file_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    with fault_case("full disk: fsync"):
        out = tmp_path / "o"
        real_fsync = os.fsync

        def full(fd):
            if os.readlink(f"/proc/self/fd/{fd}").endswith("linearization.json"):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real_fsync(fd)

        monkeypatch.setattr(os, "fsync", full)
        assert main([*LINEARIZE, "--out", str(out)]) == 1
        line = capsys.readouterr().err.strip()
        assert line == f"drake-ibvs: error: No space left on device: {out / 'linearization.json'}"
        assert not leftovers(tmp_path) and not out.exists()
        monkeypatch.setattr(os, "fsync", real_fsync)
        linearized(out)  # the same folder, once there is room


# ---- commands on nested folders ------------------------------------------------------------------


def hold_lock(folder):
    """The lock of ``folder`` held as a running command holds it."""
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    handle = open(folder / files.LOCK_FILE, "a")  # noqa: SIM115
    fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return handle


def test_a_command_into_a_subfolder_of_a_busy_folder_is_refused(tmp_path, capsys):
    with fault_case("nested folders: inside a busy one"):
        top = tmp_path / "cmp"
        with hold_lock(top):
            refused(
                capsys, [*LINEARIZE, "--out", str(top / "stereo")], "another drake-ibvs command"
            )
            refused(capsys, [*LINEARIZE, "--out", str(top / "a" / "b")], str(top))
        assert not (top / "stereo").exists()
        linearized(top / "stereo")


@pytest.mark.slow
def test_a_command_over_a_busy_subfolder_is_refused(tmp_path, capsys):
    with fault_case("nested folders: around a busy one"):
        top = tmp_path / "cmp"
        argv = ["compare", "paper-case1", "--set", "duration=0.05", "-q", "--out", str(top)]
        assert main(argv) == 0
        assert {"stereo", "mono_desired"} <= visible(top)
        with hold_lock(top / "stereo"):  # a simulate writing into compare's stereo folder
            refused(capsys, argv, str(top / "stereo"), "in use by another drake-ibvs command")
            assert (top / "stereo" / "summary.json").exists()
        # Once it is done, its run is compare's to replace (it has its own manifest).
        assert (
            main(
                [
                    "simulate",
                    "paper-case1",
                    "--set",
                    "duration=0.05",
                    "-q",
                    "--out",
                    str(top / "stereo"),
                ]
            )
            == 0
        )
        assert main(argv) == 0 and not leftovers(top)
        manifest = json.loads((top / files.MANIFEST_FILE).read_text())
        assert manifest["written_by"] == "drake-ibvs" and "stereo" in manifest["folders"]


def held_by_another(folder) -> bool:
    """Whether another process holds the lock of ``folder``."""
    import fcntl

    try:
        fd = files.open_regular(folder / files.LOCK_FILE, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


@pytest.mark.slow
def test_a_simulate_into_a_running_compares_subfolder_is_refused(tmp_path, capsys):
    """Two real commands: ``compare`` into a folder, and, while it runs, ``simulate`` into one of
    its per-Jacobian subfolders (refused), then ``compare`` stopped by Ctrl-C."""
    import signal

    from faultlib import Command, wait_for

    with fault_case("nested folders: two commands"):
        top = tmp_path / "cmp"
        process = Command(["compare", "paper-case1", "--out", top], cwd=tmp_path)
        try:
            wait_for(lambda: held_by_another(top), 60, "compare's lock", process)
            argv = ["simulate", "paper-case1", "--set", "duration=0.05", "-q"]
            refused(capsys, [*argv, "--out", str(top / "stereo")], str(top), "another drake-ibvs")
            os.killpg(process.pid, signal.SIGINT)
            code = process.finish(60)
        finally:
            if process.poll() is None:
                process.kill_group()
        assert code in (0, 130), process.err
        assert not leftovers(tmp_path)
        assert code == 0 or not top.exists() or visible(top) == set()


# ---- a new result never coexists with an old one; every target checked before the run (#22) ---


@pytest.mark.slow
def test_a_sweep_killed_in_a_folder_of_an_earlier_sweep_leaves_no_old_result(tmp_path):
    """The earlier complete sweep.json (another slice) is removed when the new sweep claims the
    folder, before its work: the new sweep SIGKILLed mid-run leaves no sweep.json that reads as
    its result (the next command cleans the killed one's temporary folder)."""
    from faultlib import Command, wait_for

    with fault_case("stale: an earlier sweep"):
        out = tmp_path / "sweep"
        small = ["sweep", "paper-case1", "--grid", "2", "--jacobians", "stereo", "--sensor", "off"]
        assert (
            main([*small, "--slice", "lateral_tilt", "-q", "--workers", "1", "--out", str(out)])
            == 0
        )
        assert json.loads((out / "sweep.json").read_text())["complete"] is True
        args = ["sweep", "paper-case2", "--slice", "random", "--samples", "4000", "--batch", "40"]
        args += ["--sensor", "off", "--workers", "1", "--progress", "--out", out]
        process = Command(args, cwd=tmp_path)
        try:
            wait_for(process.finished_runs, 120, "a finished chunk", process)
            assert not (out / "sweep.json").exists()  # cleared at the claim, before the work
            process.kill_group()
        finally:
            if process.poll() is None:
                process.kill_group()
        assert visible(out) <= {n for n in os.listdir(out) if n.startswith(".drake-ibvs.staging-")}
        linearized(out)


@pytest.mark.parametrize(
    "target, contains",
    [
        ("other/summary.json", "a name drake-ibvs gives its own results"),
        ("other/sweep.csv", "a name drake-ibvs gives its own results"),
        ("done/replay.html", "another drake-ibvs output folder"),
    ],
)
def test_a_replay_may_never_replace_a_result_of_the_tool(tmp_path, capsys, target, contains):
    with fault_case("target: the replay over a result"):
        linearized(tmp_path / "done")
        (tmp_path / "other").mkdir()
        before = snapshot(tmp_path)
        argv = ["simulate", "paper-case1", "-q", "--out", str(tmp_path / "run")]
        refused(
            capsys, [*argv, "--meshcat-html", str(tmp_path / target)], "--meshcat-html", contains
        )
        assert snapshot(tmp_path) == before  # checked before the run: nothing written


def test_the_frames_folder_is_never_named_as_one_of_the_tools_files(tmp_path, capsys):
    with fault_case("target: the frames over a result"):
        out = tmp_path / "run"
        argv = ["simulate", "paper-experiment-rendered", "-q", "--out", str(out)]
        refused(capsys, [*argv, "--save-frames", str(out / "summary.json")], "--save-frames")
        assert not out.exists()


def test_a_huge_sparse_file_is_never_read_whole(tmp_path, capsys):
    """A 3 GiB sparse summary.json (listed by the manifest: removed unread) and a 3 GiB sparse
    manifest (read up to its 1 MiB cap, then refused in one line)."""
    with fault_case("size: a 3 GiB sparse file"):
        out = tmp_path / "run"
        linearized(out)
        write_manifest(out, ["linearization.json", "summary.json"])
        with open(out / "summary.json", "wb") as f:
            f.truncate(3 << 30)
        linearized(out)  # the listed file is removed, never read
        with open(out / files.MANIFEST_FILE, "wb") as f:
            f.truncate(3 << 30)
        refused(capsys, [*LINEARIZE, "--out", str(out)], "not a drake-ibvs manifest")


def test_a_finished_command_leaves_no_lock_file(tmp_path):
    out = tmp_path / "lin"
    linearized(out)
    assert not (out / files.LOCK_FILE).exists()
    linearized(out)  # and the next command into the folder makes its own
    assert not (out / files.LOCK_FILE).exists()


def test_a_lock_of_a_removed_lock_file_does_not_count(tmp_path, monkeypatch):
    # The race the removal opens: a command opens the lock file, the command that held it ends
    # and removes it, then the first locks the removed file. It must see the name gone and retry.
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / files.LOCK_FILE).write_text("")
    real_open = files.OutputFolder._open_lock
    calls = []

    def racing(self):
        real_open(self)
        calls.append(self._lock_fd)
        if len(calls) == 1:
            os.unlink(folder / files.LOCK_FILE)  # the other command ends meanwhile

    monkeypatch.setattr(files.OutputFolder, "_open_lock", racing)
    claimed = files.OutputFolder.claim(folder, command="test")
    try:
        assert len(calls) == 2
        now = os.stat(folder / files.LOCK_FILE)
        assert claimed.lock_identity == (now.st_dev, now.st_ino)
    finally:
        claimed.close()
