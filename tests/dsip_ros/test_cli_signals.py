import subprocess
import sys

# a parent that ignores and blocks SIGINT (both survive exec); the CLI must still get Ctrl-C
CHILD = ("import signal; from dsip_ros.cli import _reset_interrupt_signals; _reset_interrupt_signals(); "
         "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler, "
         "signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set()))")
PARENT = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
          "signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}); "
          f"os.execv(sys.executable, [sys.executable, '-c', {CHILD!r}])")


def test_the_cli_takes_back_an_ignored_or_blocked_sigint():
    out = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False"]
