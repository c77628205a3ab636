"""How much memory a new allocation may take (the limits of the random walk and of voxel images)."""

from __future__ import annotations

__all__ = ["available_memory"]


def available_memory() -> int | None:
    """Bytes a new allocation may take, or None where it cannot be read (not Linux).

    ``MemAvailable`` of ``/proc/meminfo``, and at most what the cgroup v2 memory limit leaves.
    """
    avail = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        return None
    if avail is None:
        return None
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            top = fh.read().strip()
        if top != "max":
            with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
                used = int(fh.read().strip())
            avail = min(avail, max(0, int(top) - used))
    except (OSError, ValueError):
        pass
    return avail
