"""What a command used: its peak resident memory, as the outputs record it ("peak_memory").

On Linux the figure is the process's own high-water mark (VmHWM of /proc/self/status):
ru_maxrss is not, for a process started from a larger one (Python starts children by vfork
and exec, and the kernel carries the parent's high-water mark across the exec: a 3 s
experiment started from a 1.2 GB test process read 1.2 GB, measured)."""

from __future__ import annotations

import sys
from pathlib import Path


def vm_hwm_bytes(pid: int | str = "self") -> int | None:
    """A process's own high-water mark of resident memory (Linux: /proc/PID/status); None
    where unknown."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def peak_memory_bytes() -> int | None:
    """This process's peak resident memory so far; None where unknown."""
    hwm = vm_hwm_bytes()
    if hwm is not None:
        return hwm
    try:
        import resource  # POSIX only
    except ImportError:
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)  # bytes on macOS, KiB elsewhere


def peak_memory(workers_bytes: int | None = None) -> dict:
    """This process's peak resident memory so far and, when given, that of its largest
    worker process (each worker's own, as it reported it), MiB."""
    own = peak_memory_bytes()
    return {"process_mib": None if own is None else round(own / 2**20, 1),
            "largest_worker_mib": None if not workers_bytes else round(workers_bytes / 2**20, 1)}
