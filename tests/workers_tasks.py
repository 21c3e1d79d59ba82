"""Module-level tasks for tests/test_workers.py (spawned workers import them by name)."""

import os
import signal


def square(x):
    return x * x


def fail_on(x, bad):
    if x == bad:
        from lipsync.errors import InputError

        raise InputError("cannot use this one", f"item-{x}.npz")
    return x


def die_on(x, bad):
    if x == bad:
        os.kill(os.getpid(), signal.SIGKILL)
    return x


def exit_with(message):
    raise SystemExit(message)


class Unpicklable(Exception):
    def __init__(self, a, b):  # pickle cannot rebuild it from args
        super().__init__(f"{a}-{b}")


def raise_unpicklable():
    raise Unpicklable(1, 2)


def failing_init():
    raise RuntimeError("no MeshIK for this character")
