"""One folder, one job: the lock and the claim every command takes on its output folder.

A command that writes a folder (``cosim run``, ``cosim track``, ``cosim batch``) claims it
first, for as long as it runs::

    with claim_folder(out, command="risk", job=digest, what="thesis-A, 200 runs, seed 1",
                      overwrite=args.overwrite) as claim:
        ...                       # every check that can refuse comes before this block
        rrd = claim.make_folder(args.rrd_dir, "--rrd-dir")  # a folder the job writes too
        ...                       # the work; write the files of COMMAND_FILES["risk"]
        claim.finish()            # the job is complete

and a new command adds its files to ``COMMAND_FILES`` (the file that defines its folder
first). The claim:

- locks the folder: ``fcntl.flock`` on ``DIR/.cosim.lock`` (the kernel drops it when the holder
  dies, however it dies); the file names its holder (pid, host, command line, start time). A
  folder whose lock is held is refused at once: ``FolderBusy``.
- reads what holds the folder: the marker ``DIR/.cosim-job.json`` (the command, its job digest,
  a description, its files, ``unfinished`` or ``complete``), or, in a folder written without
  one, the files a command leaves. A folder held by another command or another job is refused
  (``FolderRefused``, exit status 2: one line naming the folder, what holds it and the way
  out) unless ``overwrite``; ``rerun`` takes a folder that holds this very job (its files are
  written again, the same bytes); ``resume`` takes only a folder that holds a job of this
  command, which the command then checks itself (a batch against its parts).
- refuses a folder inside another job's folder (a parent with a marker), whatever the flags.
- with ``overwrite``, first checks that every file of the old job can be removed (writable
  folders, no other job's folder among them) and removes nothing otherwise; then removes them
  in the reverse order of ``COMMAND_FILES`` (results first, the files that define the job and
  the marker last), so an error midway leaves the old job as a smaller one of its kind (a
  batch with fewer parts still resumes), never a folder that hints a resume that fails.
- never removes a file the job reads (``inputs``: ``cosim track D/record.parquet --out D
  --overwrite`` is refused, not left without its record).
- leaves nothing behind when refused or when the job ends without writing a file: the
  folders it made, its lock file and its marker are removed again.

A file a job writes outside its folder (``--rrd FILE``, ``--rrd-dir``) may not lie in another
job's folder either (``check_outside_other_jobs``).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shlex
import shutil
import socket
import stat
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..io import outputs

MARKER = ".cosim-job.json"
LOCK_NAME = ".cosim.lock"
MARKER_FORMAT = 1

# The files each command writes in its folder, the one that defines the folder first: what
# --overwrite removes, and how a folder written without a marker is known.
COMMAND_FILES = {
    "batch": ("batch.json", "parts", "runs.parquet", "run_facts.parquet", "metrics.json",
              "scenario.toml", "versions.json", "chunks.json"),
    "run": ("run.parquet", "record.parquet", "summary.json"),
    "track": ("track.parquet", "summary.json"),
    "risk": ("study.json", "unmitigated", "tracker", "sensor-oracle", "oracle", "blocks",
             "risk.json"),
    "encounters": ("encounters.json", "tracks", "geometry.csv", "scenario.toml"),
}


class FolderRefused(Exception):
    """An output folder this command may not use (another job's, inside another job's, or one
    --overwrite cannot clear); exit status 2. The message names the folder, what holds it and
    the way out."""


class FolderBusy(FolderRefused):
    """Another command holds the folder's lock."""


@dataclass(frozen=True)
class Holder:
    """What holds a folder: a command's job, from its marker or (``legacy``) its files."""

    command: str
    job: str | None
    what: str
    state: str
    files: tuple
    legacy: bool = False

    def text(self, out, already=""):
        """The holder in a message: 'a cosim batch (thesis-A, 45 runs, seed 7, complete)'."""
        if self.legacy:
            present = [n for n in self.files if (out / n).exists()]
            return f"files of an earlier cosim {self.command}{already} ({', '.join(present)})"
        return f"a cosim {self.command}{already} ({self.what}, {self.state})"


def job_digest(*parts):
    """A job's digest: SHA-256 of its defining values as canonical JSON, 20 hex digits."""
    text = json.dumps(outputs._clean(list(parts)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def file_sha256(path):
    """The SHA-256 of a file's bytes (an input that defines a job)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_holder(out, command=None):
    """What holds ``out`` (a Holder), or None. Without a marker a folder is held by the command
    whose defining file is there, or by ``command`` if any of its own files are."""
    out = Path(out)
    try:
        doc = json.loads((out / MARKER).read_text(encoding="utf-8"))
        return Holder(str(doc["command"]), doc.get("job"), str(doc.get("what", "")),
                      str(doc.get("state", "unfinished")), tuple(doc.get("files") or ()))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass  # no marker, or a damaged one: the files tell
    for name, files in COMMAND_FILES.items():
        present = [f for f in files if (out / f).exists()]
        if present and (name == command or files[0] in present):
            return Holder(name, None, "", "unknown", files, legacy=True)
    return None


def enclosing_job(out):
    """The nearest parent folder of ``out`` that another job holds, with its Holder, or
    None."""
    for parent in Path(out).resolve().parents:
        try:
            marked = (parent / MARKER).is_file()
        except OSError:  # a parent this user cannot search: the folder is refused later
            marked = False
        if marked:
            return parent, read_holder(parent)
    return None


class Claim:
    """A claimed folder (``claim_folder``): ``path``, ``make_folder``, ``finish``."""

    def __init__(self, path, command, job, what, files, part_of=None):
        self.path, self.command, self.job, self.what, self.files = path, command, job, what, \
            files
        self.part_of = part_of  # the job whose folder holds this one (a risk study's arm)
        self.made = []  # folders this claim created, outermost first
        self.found = None  # what held the folder when it was claimed (a Holder), or None

    def make_folder(self, path, flag):
        """Create (and prove writable) a folder the job writes besides its own; removed again
        with the claim if the job leaves nothing."""
        self.made += _missing_dirs(Path(path))
        return outputs.ensure_folder(path, flag)

    def write_marker(self, state):
        doc = {"format": MARKER_FORMAT, "command": self.command, "job": self.job,
               "what": self.what, "state": state, "files": list(self.files)}
        if self.part_of is not None:
            doc["part_of"] = self.part_of
        outputs.write_json(self.path / MARKER, doc)

    def finish(self):
        """The job is complete: the marker says so."""
        self.write_marker("complete")

    def holds_output(self):
        return any((self.path / n).exists() for n in self.files)


@contextlib.contextmanager
def claim_folder(out, command, job, what, *, overwrite=False, resume=False, rerun=False,
                 resumable=False, flag="--out", within=None, inputs=()):
    """Claim ``out`` for one job of ``command`` (see the module's description); yields a
    Claim. ``what``: the job in a few words, for messages (a batch: "thesis-A, 45 runs, seed
    7"); ``resumable``: the command finishes an unfinished job of its own with --resume (the
    way out a refusal names). Raises FolderRefused or FolderBusy (nothing changed),
    outputs.UnusableFolder (a folder that cannot be written). ``within``: the Claim of the job
    this one is a part of (a risk study's arm batch), whose folder may hold this one.
    ``inputs``: files the job reads, which ``overwrite`` must not remove."""
    out = Path(out)
    label = f"{flag} {out}"
    files = COMMAND_FILES[command]
    outer = enclosing_job(out)
    if outer is not None:
        parent, holder = outer
        own = (within is not None and parent == Path(within.path).resolve()
               and holder is not None and holder.job == within.job)
        if not own:
            raise FolderRefused(f"{label}: is inside the folder of another job ({parent} "
                                f"holds {holder.text(parent)}); allowed: an {flag} outside it")
    claim = Claim(out, command, job, what, files,
                  part_of=None if within is None else within.job)
    if resume and not out.is_dir():
        raise FolderRefused(f"{label}: no such directory; nothing to resume")
    claim.made = _missing_dirs(out)
    lock = None
    wrote_marker = False
    try:
        outputs.ensure_folder(out, flag)
        lock = FolderLock(out, label, flag)
        holder = claim.found = read_holder(out, command)
        if resume:
            if holder is None or holder.command != command:
                held = "nothing" if holder is None else holder.text(out)
                raise FolderRefused(f"{label}: holds no cosim {command} to resume (it holds "
                                    f"{held})")
        elif holder is not None and not (rerun and holder.command == command
                                         and holder.job == job):
            if not overwrite:
                finish = (f"--resume {out} to finish it, " if resumable and holder.command ==
                          command and holder.state != "complete" else "")
                raise FolderRefused(f"{label}: holds {holder.text(out, ' already')}; allowed: "
                                    f"{finish}--overwrite to replace it, or another {flag}")
            _remove_job(out, holder, label, inputs)
        if not resume or holder.legacy:
            claim.write_marker("unfinished")
            wrote_marker = True
        lock.announce(command)
    except BaseException:
        _undo(claim, lock, wrote_marker)
        raise
    try:
        yield claim
    finally:
        if wrote_marker and not resume and not claim.holds_output():
            _undo(claim, lock, True)  # the job wrote nothing: leave nothing either
        else:
            lock.release()


def _undo(claim, lock, marker):
    """Leave the folder as the claim found it: no marker, lock file or folder of ours."""
    if marker:
        outputs.remove_quietly(claim.path / MARKER)
    if lock is not None:
        lock.release(remove=lock.created)
    for folder in reversed(claim.made):
        with contextlib.suppress(OSError):
            folder.rmdir()  # only if empty: never another's files


def _missing_dirs(path):
    """The folders that creating ``path`` would make, outermost first."""
    missing = []
    for p in [path, *path.parents]:
        if p.exists():
            break
        missing.append(p)
    return missing[::-1]


def _remove_job(out, holder, label, inputs=()):
    """Remove the files of the job that holds ``out``, once every one is known to be
    removable (and none is one of ``inputs``, the files the new job reads); results first,
    the defining files and the marker last."""
    names = [n for n in reversed(holder.files)
             if n != MARKER and ((out / n).exists() or (out / n).is_symlink())]
    if not holder.legacy:
        names.append(MARKER)
    read = [Path(p).resolve() for p in inputs]
    for name in names:
        path = out / name
        target = path.resolve()
        for used in read:
            if used == target or target in used.parents:
                raise FolderRefused(f"{label}: --overwrite would remove {path}, which this "
                                    "command reads; nothing was removed; allowed: copy it out "
                                    "of the folder first, or another --out")
        _check_removable(out, label, path)
        if path.is_dir() and not path.is_symlink():
            for root, dirs, fnames in os.walk(path):
                here = Path(root)
                if MARKER in fnames and (holder.job is None or _part_of(here) != holder.job):
                    raise FolderRefused(f"{label}: --overwrite would remove {here}, the folder "
                                        "of another job; allowed: move it out first, or "
                                        "another --out")
                for n in [*dirs, *fnames]:
                    _check_removable(out, label, here / n)
    for name in names:
        path = out / name
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        except OSError as exc:
            where = exc.filename or path
            raise FolderRefused(f"{label}: cannot remove {where} ({outputs.os_cause(exc)}); "
                                "the rest of the old job is kept") from None


def check_outside_other_jobs(path, flag, own, folder=False):
    """Refuse a file (or, with ``folder``, a folder) a job writes besides its own folder
    ``own`` (``--rrd FILE``, ``--rrd-dir DIR``) where it would lie in another job's folder: a
    folder that holds another job (its marker or its files), or one inside such a folder. In
    ``own`` (or below it) it is the job's own."""
    path, own = Path(path).resolve(), Path(own).resolve()
    if path == own or own in path.parents:
        return
    where = path if folder else path.parent
    try:
        holder = read_holder(where) if where.is_dir() else None
    except OSError:
        holder = None
    found = (where, holder) if holder is not None else enclosing_job(where)
    if found is not None:
        folder, holder = found
        held = holder.text(folder) if holder is not None else "a job"
        raise FolderRefused(f"{flag} {path}: lies in the folder of another job ({folder} "
                            f"holds {held}); allowed: a path outside it, or in the command's "
                            f"own folder {own}")


def _part_of(folder):
    """The job a folder's marker says it is a part of (a risk study's arm), or None."""
    try:
        return json.loads((folder / MARKER).read_text(encoding="utf-8")).get("part_of")
    except (OSError, ValueError, AttributeError):
        return None


def _check_removable(out, label, path):
    """Refuse (nothing removed yet) a path whose folder does not let it be removed."""
    folder = path.parent
    why = None
    if not os.access(folder, os.W_OK | os.X_OK):
        why = "Read-only file system" if _read_only(folder) else "Permission denied"
    elif not os.access(path, os.W_OK, follow_symlinks=False) and _pinned(path):
        why = "Operation not permitted: immutable or append-only"
    else:
        try:
            st, fst = path.lstat(), folder.stat()
        except OSError:
            return
        uid = os.geteuid()
        if fst.st_mode & stat.S_ISVTX and uid not in (0, st.st_uid, fst.st_uid):
            why = "Permission denied (sticky folder)"
    if why is not None:
        raise FolderRefused(f"{label}: --overwrite cannot remove {path} ({why}); nothing was "
                            "removed; allowed: make it writable, or another --out")


_FS_IOC_GETFLAGS = 0x80086601
_FS_PINNED = 0x10 | 0x20  # FS_IMMUTABLE_FL, FS_APPEND_FL: not even root removes such a file


def _pinned(path):
    """Whether ``path`` carries Linux's immutable or append-only flag (chattr +i, +a)."""
    if not sys.platform.startswith("linux") or path.is_symlink():
        return False
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError:
        return False
    try:
        flags = struct.unpack("i", fcntl.ioctl(fd, _FS_IOC_GETFLAGS, b"\0" * 8)[:4])[0]
    except OSError:
        return False
    finally:
        os.close(fd)
    return bool(flags & _FS_PINNED)


def _read_only(folder):
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return False


class FolderLock:
    """An exclusive lock on a folder (``fcntl.flock`` on ``DIR/.cosim.lock``), held while a
    command works there; the file names its holder (pid, host, command line, start time). The
    kernel drops it when the holder dies, however it dies. ``created``: this lock made the
    file (so a refused command can remove it again)."""

    def __init__(self, out, label, flag="--out"):
        self.path = Path(out) / LOCK_NAME
        self.fd = None
        for _ in range(10):  # until the file we lock is the one at the path (see release)
            try:
                fd, self.created = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL,
                                           0o666), True
            except FileExistsError:
                try:
                    fd, self.created = os.open(self.path, os.O_RDWR), False
                except FileNotFoundError:
                    continue
            except OSError as exc:
                raise outputs.UnusableFolder(label, outputs.os_cause(exc)) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                command, holder = _holder_text(fd)
                os.close(fd)
                raise FolderBusy(f"{label}: another cosim {command} is running in this folder "
                                 f"({holder}); allowed: wait for it to end, or another "
                                 f"{flag}") from None
            except OSError as exc:
                os.close(fd)
                raise outputs.UnusableFolder(label, f"cannot lock {self.path}: "
                                             f"{outputs.os_cause(exc)}") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                return
            os.close(fd)  # its holder removed it before we locked it: lock the new one
        raise outputs.UnusableFolder(label, f"cannot lock {self.path}: it keeps changing")

    def announce(self, command):
        """Name the holder in the lock file: the command, its process, its command line."""
        info = {"job": command, "pid": os.getpid(), "host": socket.gethostname(),
                "command": shlex.join(["cosim", *sys.argv[1:]]) if sys.argv else "",
                "started": time.strftime("%Y-%m-%d %H:%M:%S %z")}
        with contextlib.suppress(OSError):  # a full disk: the lock holds all the same
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, (json.dumps(info) + "\n").encode(), 0)

    def release(self, remove=False):
        """Unlock; with ``remove`` also remove the file (while still holding it, so a command
        waiting for it finds it gone and locks a new one)."""
        if self.fd is not None:
            if remove:
                outputs.remove_quietly(self.path)
            os.close(self.fd)  # closing the descriptor releases the lock
            self.fd = None


def _holder_text(fd):
    """(command, its process in words) from a held lock file."""
    try:
        info = json.loads(os.pread(fd, 65536, 0).decode() or "{}")
    except ValueError:
        info = {}
    if not isinstance(info, dict) or not info:
        return "command", "holder unknown"
    return str(info.get("job", "command")), (
        f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}: "
        f"{info.get('command')}")
