"""Small helpers shared by benchmark scripts: atomic writes, the command that made a result."""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def command_line() -> str:
    """The command that is running, as a user would type it."""
    return " ".join(shlex.quote(a) for a in [Path(sys.executable).name, *sys.argv])


def git_revision() -> str:
    """The commit the code ran at, with ``+dirty`` when the work tree had changes."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
        ).stdout.strip()
    except OSError:
        return "unknown"
    return f"{rev}+dirty" if dirty else rev or "unknown"


def _cpuinfo(field: str) -> str | None:
    """The first value of ``field`` in ``/proc/cpuinfo`` (Linux), or None."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_model() -> str:
    """The CPU's model name (Linux: ``/proc/cpuinfo``), else the platform's processor."""
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux: ``/proc/cpuinfo``; empty elsewhere)."""
    return set((_cpuinfo("flags") or "").split())


def cpu_kind() -> str:
    """The CPU model with torch's kernel set, e.g. ``"AMD EPYC (AVX2)"`` (and MKL's code path
    where ``MKL_CBWR`` pins it: ``"AMD EPYC (AVX2, MKL_CBWR=AVX2)"``): what a PILCO run's
    rounding depends on besides the code, the seed and the thread count."""
    import torch

    mkl = os.environ.get("MKL_CBWR")
    pinned = f", MKL_CBWR={mkl}" if mkl else ""
    return f"{cpu_model()} ({torch.backends.cpu.get_cpu_capability()}{pinned})"


def machine() -> dict[str, Any]:
    """What the numbers were measured on, and at which commit. The CPU model and torch's
    kernel set (``cpu_capability``, which ``ATEN_CPU_CAPABILITY`` can pin) are recorded
    because PILCO runs are bit-identical only on one kind of CPU: other kernels round
    differently, and a run's chaos does the rest. ``mkl_cbwr`` is MKL's pinned code path, if
    any."""
    import torch

    return {
        "git": git_revision(),
        "python": platform.python_version(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl_cbwr": os.environ.get("MKL_CBWR") or None,
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


#: suffix of the temporary file of an atomic write: ``.<name>.tmp-<pid>``
TMP_MARK = ".tmp-"


def temp_path(path: Path) -> Path:
    """The temporary file an atomic write of ``path`` goes through: ``.<name>.tmp-<pid>``,
    beside it (one rename away) and named so that :func:`remove_stale_temps` finds it."""
    return path.parent / f".{path.name}{TMP_MARK}{os.getpid()}"


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write bytes so that a reader never sees a half-written file (write, fsync, rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if err.filename is None:  # fsync and write name no file: name the one written
            raise OSError(err.errno, err.strerror or str(err), str(path)) from err
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """Write text atomically (see :func:`write_bytes_atomic`), UTF-8, newlines as given."""
    write_bytes_atomic(path, text.encode())


def _alive(pid: int, since: float) -> bool:
    """Whether process ``pid`` runs and started before ``since`` (else the pid was reused)."""
    if pid == os.getpid():
        return True
    if os.name != "posix":  # os.kill(pid, 0) would signal the process on Windows
        return time.time() - since < 86_400
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    try:  # Linux: a process that started after the file was written is not its writer
        with open(f"/proc/{pid}/stat") as fh:
            ticks = int(fh.read().rpartition(")")[2].split()[19])  # field 22, starttime
        with open("/proc/stat") as fh:
            boot = next(int(line.split()[1]) for line in fh if line.startswith("btime"))
        return boot + ticks / os.sysconf("SC_CLK_TCK") <= since + 1
    except (OSError, ValueError, IndexError, StopIteration):
        return True


def remove_stale_temps(root: Path) -> list[Path]:
    """Remove the temporary files (and report folders) of writes killed midway under
    ``root``: those whose writer (the pid in the name) is gone. A live writer's are left.

    :param root: a study folder.
    :return: the files removed.
    """
    import shutil

    removed = []
    for tmp in sorted(root.rglob(f".*{TMP_MARK}*")):
        pid = tmp.name.rpartition(TMP_MARK)[2]
        if not pid.isdigit() or any(p in removed for p in tmp.parents):
            continue
        try:
            if not _alive(int(pid), tmp.stat().st_mtime):
                if tmp.is_dir():  # a report being written into its own folder
                    shutil.rmtree(tmp)
                else:
                    tmp.unlink()
                removed.append(tmp)
        except FileNotFoundError:  # its writer renamed it meanwhile
            continue
    return removed


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON atomically (see :func:`write_text_atomic`)."""
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def encode_array(values: Any, dtype: str = "float32") -> dict[str, Any]:
    """A numeric array as compact JSON: its dtype, shape and little-endian bytes in base64
    (float32 final states of 12 100 episodes: 330 kB instead of ~1 MB of decimal text)."""
    import base64

    import numpy as np

    array = np.ascontiguousarray(values, dtype=np.dtype(dtype).newbyteorder("<"))
    return {
        "dtype": dtype,
        "shape": list(array.shape),
        "base64": base64.b64encode(array.tobytes()).decode("ascii"),
    }


def decode_array(record: dict[str, Any]) -> Any:
    """The array :func:`encode_array` wrote.

    :raises ValueError: when the bytes do not fill the recorded shape.
    """
    import base64

    import numpy as np

    dtype = np.dtype(record["dtype"]).newbyteorder("<")
    raw = base64.b64decode(record["base64"])
    shape = tuple(int(n) for n in record["shape"])
    if len(raw) != dtype.itemsize * int(np.prod(shape)):
        raise ValueError(f"array of shape {shape} and dtype {dtype} cannot hold {len(raw)} bytes")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="))
