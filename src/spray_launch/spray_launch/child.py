"""The launcher's exec wrapper: prepares a child process, then becomes the node's program (os.execvp).

    python -I -S <this file> --parent <launcher pid> [--death-signal TERM] [--block-signal USR1]
        [--nice N | --policy fifo --priority P] -- argv...

(also `python -m spray_launch.child ...`). In order:
1. `prctl(PR_SET_PDEATHSIG, sig)` (Linux, through ctypes): when the launcher dies, even by `kill -9`, the kernel
   sends the child `sig` (SIGTERM: a node's last word, the driver's zero command, the planner's nozzle=false;
   the arm guard asks for SIGUSR1, its stop). It survives exec. The signal is tied to the launcher's thread that
   started the child: the supervisor starts its children from one long-lived thread.
2. `getppid()` is still `--parent`: the launcher may have died before step 1 (the race the death signal cannot
   cover); then the child exits at once with code 3 instead of running orphaned.
3. `--block-signal`: that signal blocked (the mask survives exec): the arm guard's trigger, SIGUSR1, which would
   kill a process that has no handler yet, then waits pending until the guard takes it (sigwaitinfo).
   SIGINT and SIGQUIT back to their defaults: a launcher started as a background job of a script inherits them
   ignored, exec keeps ignored signals ignored, and Python then installs no handler: the node would not hear
   the stop's SIGINT.
4. The scheduling priority of the graph file's `priority` key (graph.py): `nice` (setpriority, and the nice of
   the child's own autogroup where the kernel has autogroups: `set_own_autogroup_nice`) or a real-time `policy`
   (sched_setscheduler, SCHED_FIFO / SCHED_RR), before exec so every thread the node creates inherits it. A
   request the system refuses (EPERM) is reported on stdout (the node's log, which the launcher repeats on its
   console) and the node runs at normal priority.
5. `os.execvp(argv[0], argv)`: same pid, so the launcher supervises the program itself.

Standard library only (it runs with -I -S: no site, no ROS bootstrap, about 20 ms).
"""

from __future__ import annotations

import ctypes
import errno
import os
import signal
import sys

PR_SET_PDEATHSIG = 1
REPORT_PREFIX = "spray_launch.child: "  # lines the supervisor repeats on its console
EXIT_PARENT_GONE = 3
EXIT_USAGE = 2
POLICIES = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR"}
AUTOGROUP = "/proc/self/autogroup"


def set_death_signal(sig: int) -> None:
    """prctl(PR_SET_PDEATHSIG, sig); OSError when the kernel refuses (or this is not Linux)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(sig), ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0)) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"prctl(PR_SET_PDEATHSIG): {os.strerror(err)}")


def describe_priority(priority: dict | None) -> str:
    if not priority:
        return "normal priority"
    if "nice" in priority:
        return f"nice {priority['nice']}"
    return f"{POLICIES[priority['policy']]} priority {priority['priority']}"


def set_own_autogroup_nice(nice: int) -> bool:
    """The nice value of this process's autogroup (Linux, CONFIG_SCHED_AUTOGROUP), if this process leads its own
    session (the supervisor starts every child with start_new_session: one autogroup each). With autogroups on,
    the CPU is shared fairly between the groups first, and a process's own nice counts only inside its group:
    a node at nice -10 alone in its group weighed no more than a busy process of another session (busy realtime
    runs: 1 of 9 leaves effective without this, 6 of 9 with it). False when not applicable (no autogroups, or a
    group shared with other processes, which it must not change); OSError when refused."""
    if os.getsid(0) != os.getpid() or not os.path.exists(AUTOGROUP):
        return False
    with open(AUTOGROUP, "w") as f:
        f.write(str(int(nice)))
    return True


def apply_priority(
    priority: dict | None, setpriority=None, sched_setscheduler=None, autogroup_nice=None
) -> tuple[bool, str]:
    """Apply `{"nice": n}` or `{"policy": "fifo"|"rr", "priority": p}` to this process (a nice to its own
    autogroup too: `set_own_autogroup_nice`). Returns (applied, report); never raises for a refused request
    (PermissionError, or another OSError such as EINVAL): the process then keeps its normal priority and the
    report says why. The system calls can be injected (tests)."""
    if not priority:
        return True, "normal priority"
    setpriority = setpriority or os.setpriority
    sched_setscheduler = sched_setscheduler or os.sched_setscheduler
    autogroup_nice = autogroup_nice or set_own_autogroup_nice
    what = describe_priority(priority)
    note = ""
    try:
        if "nice" in priority:
            setpriority(os.PRIO_PROCESS, 0, int(priority["nice"]))
            try:
                if autogroup_nice(int(priority["nice"])):
                    note = " (its autogroup's too)"
            except OSError as exc:
                note = (
                    f" (its autogroup's nice not set: {exc.strerror or exc}; it counts against its own "
                    "session's processes only)"
                )
        else:
            policy = getattr(os, POLICIES[priority["policy"]])
            sched_setscheduler(0, policy, os.sched_param(int(priority["priority"])))
    except OSError as exc:
        code = errno.errorcode.get(exc.errno, "") if exc.errno else ""
        why = code or type(exc).__name__
        return False, (f"{what} not permitted ({why}: {exc.strerror or exc}): running at normal priority")
    return True, f"running at {what}{note}"


def _signal_number(name: str) -> int:
    return int(getattr(signal, "SIG" + name.upper().removeprefix("SIG")))


def _parse(argv: list[str]) -> tuple[dict, list[str]]:
    if "--" not in argv:
        raise ValueError("expected options, then -- and the program's argv")
    cut = argv.index("--")
    opts, program = argv[:cut], argv[cut + 1 :]
    if not program:
        raise ValueError("no program after --")
    out: dict = {"parent": None, "death_signal": None, "priority": None, "block": []}
    it = iter(opts)
    prio: dict = {}
    for opt in it:
        try:
            value = next(it)
        except StopIteration:
            raise ValueError(f"{opt} needs a value") from None
        if opt == "--parent":
            out["parent"] = int(value)
        elif opt == "--death-signal":
            out["death_signal"] = _signal_number(value)
        elif opt == "--block-signal":
            out["block"].append(_signal_number(value))
        elif opt == "--nice":
            prio["nice"] = int(value)
        elif opt == "--policy":
            if value not in POLICIES:
                raise ValueError(f"--policy must be one of {', '.join(POLICIES)}, got {value!r}")
            prio["policy"] = value
        elif opt == "--priority":
            prio["priority"] = int(value)
        else:
            raise ValueError(f"unknown option {opt}")
    if prio:
        if "nice" in prio and len(prio) > 1 or "nice" not in prio and set(prio) != {"policy", "priority"}:
            raise ValueError("give --nice N, or --policy fifo|rr with --priority P")
        out["priority"] = prio
    return out, program


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        opts, program = _parse(argv)
    except (ValueError, AttributeError) as exc:
        print(f"{REPORT_PREFIX}error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    if opts["death_signal"] is not None:
        try:
            set_death_signal(opts["death_signal"])
        except OSError as exc:  # not Linux: run anyway, say so
            print(f"{REPORT_PREFIX}no death signal ({exc}): this node outlives a killed launcher", flush=True)
    if opts["parent"] is not None and os.getppid() != opts["parent"]:
        print(
            f"{REPORT_PREFIX}the launcher (pid {opts['parent']}) is gone: not starting {program[0]}",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_PARENT_GONE
    if opts["block"]:
        signal.pthread_sigmask(signal.SIG_BLOCK, set(opts["block"]))
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)
    if opts["priority"] is not None:
        _, report = apply_priority(opts["priority"])
        print(f"{REPORT_PREFIX}{report}", flush=True)
    try:
        os.execvp(program[0], program)
    except OSError as exc:
        print(f"{REPORT_PREFIX}cannot run {program[0]}: {exc}", file=sys.stderr, flush=True)
        return 127
    return 0  # not reached


if __name__ == "__main__":
    sys.exit(main())
