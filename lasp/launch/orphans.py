"""A service that `lasp bench` started dies with its launcher, even one killed by SIGKILL.

The launcher stops its services itself on every signal it can catch (processes.py,
signals.py); SIGKILL it cannot catch, and each service runs in a session of its own, so
nothing else would stop them: a killed launcher (the OOM killer, a CI job's timeout) would
leave the whole topology running, holding its ports and CPUs. So each service asks the
kernel for a signal when its parent goes (Linux `prctl(PR_SET_PDEATHSIG)`): SIGTERM, the
stop every service already handles as `docker stop` sends it (the scorer still scores what
it recorded and writes that report).

The launcher names itself in the service's environment (:data:`LAUNCHER_VAR`, its pid).
The service sets the signal at its own start-up (after exec, in its own process: no
`preexec_fn`, which is unsafe in a launcher that has threads, as a test's has), then
checks that its parent is still that pid: a launcher killed between the fork and the
prctl left it an orphan already, and it ends at once. The variable is taken out of the
environment, so the service's own children (a `lasp` command it runs) do not check it.

The kernel signals the child when the *thread* that forked it ends, not the process: the
launcher starts and stops its services from one thread, which outlives them. The
detector's compute child (shared/compute/process.py) follows the detector through its
pipe: it ends at its next call once the detector is gone.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import MutableMapping

LAUNCHER_VAR = "LASP_LAUNCHER_PID"
PR_SET_PDEATHSIG = 1  # <sys/prctl.h>
DEATH_SIGNAL = signal.SIGTERM


def launcher_env() -> dict[str, str]:
    """The variable that ties a service started now to this process (the launcher)."""
    return {LAUNCHER_VAR: str(os.getpid())}


class Orphaned(SystemExit):
    """The launcher that started this service was gone before the service could follow it."""


def die_with_launcher(env: MutableMapping[str, str] | None = None) -> bool:
    """In a service the launcher started: have the kernel send DEATH_SIGNAL when the
    launcher goes, and end now (:class:`Orphaned`) if it went already. False when this
    process was not started by a launcher or the kernel offers no such signal (not Linux)."""
    env = os.environ if env is None else env
    pid = env.pop(LAUNCHER_VAR, None)
    if not pid or not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(DEATH_SIGNAL), 0, 0, 0) != 0:
        print(f"warning: prctl(PR_SET_PDEATHSIG) failed ({os.strerror(ctypes.get_errno())}); "
              "this service will outlive a killed launcher", file=sys.stderr)
        return False
    if os.getppid() != int(pid):
        raise Orphaned(f"error: the launcher (pid {pid}) that started this service is gone")
    return True
