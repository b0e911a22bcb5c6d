"""Writing a recording's file: the encoded bytes written to a temporary file beside the target,
read back with ``rerun.chunk.RrdReader`` to check that the recording is complete (its footer,
its id, a blueprint and every entity logged), and only then renamed into place. Any failure
raises ``RecordingError`` naming the path and the cause and leaves neither the target nor the
temporary file behind."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from . import outputs


class RecordingError(Exception):
    """A recording that could not be written; the message names the path and the cause."""

    def __init__(self, path, cause):
        self.path = Path(path)
        self.cause = cause
        super().__init__(f"cannot write Rerun recording {self.path}: {cause}")


def write_verified(path, data, recording_id, entities, fsync=False):
    """Write ``data`` to a temporary file beside ``path``, check it reads back as a complete
    recording with the expected entities, then rename it onto exactly ``path``. The temporary
    is unique and names its writer, so parallel writers never share one, and the temporaries of
    killed writers in that folder are removed first."""
    outputs.remove_stale_temporaries(path.parent)
    tmp = outputs.temp_path(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        problem = check_readable(tmp, recording_id, entities)
        if problem:
            raise RecordingError(path, f"the written file does not read back: {problem}")
        os.replace(tmp, path)
    except OSError as exc:
        outputs.remove_quietly(tmp)
        raise RecordingError(path, f"{exc.strerror or exc}") from exc
    except BaseException:
        outputs.remove_quietly(tmp)
        raise


def check_readable(file, recording_id, entities):
    """None if ``file`` holds our recording (with its footer) and every expected entity."""
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():  # a file without its footer warns, then fails below
            warnings.simplefilter("ignore")
            reader = RrdReader(file)
        stores = reader.recordings()
        if [s.recording_id for s in stores] != [recording_id]:
            return f"expected recording {recording_id!r}, found {stores}"
        if not reader.blueprints():
            return "no blueprint"
        summary = reader.store().summary()
    except (ValueError, RuntimeError) as exc:  # a truncated or corrupt file
        return str(exc)
    present = {line.split()[0] for line in summary.splitlines() if line.strip()}
    missing = sorted(e for e in entities if "/" + e not in present)
    return f"entities missing: {', '.join(missing)}" if missing else None
