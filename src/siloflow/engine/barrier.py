"""A barrier for the threads of one parallel region: spin for a bounded time, then sleep.

The CPU backend runs a batch of time steps inside one parallel region (one iteration of a
``prange`` per thread) and separates the phases of a step with :func:`barrier`. A thread that
arrives early polls the barrier's generation ``spin`` times (each poll an atomic load and a
``pause``, ~10–30 ns), then sleeps on a futex until the last thread arrives and wakes it.
Alone, the phases end within a few microseconds of each other and nobody sleeps (a barrier
costs ~0.1 µs against ~10 µs for a futex round trip); next to another busy process the partner
may be descheduled for a whole time slice, and the spinner gives its core up after the bound
instead of keeping it from the partner.

The state is an int32 array of :data:`SYNC_WORDS`: the arrivals, the generation and the count
of sleepers, each in its own cache line. Every operation on it is sequentially consistent, so
what a thread wrote before the barrier is visible to every thread after it.
"""

from __future__ import annotations

import platform
import sys

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

ARRIVED, GENERATION, SLEEPERS = 0, 16, 32  # int32 words, 64 bytes apart
SYNC_WORDS = 48
_FUTEX_WAIT, _FUTEX_WAKE = 128, 129  # FUTEX_WAIT_PRIVATE, FUTEX_WAKE_PRIVATE
_SYS_FUTEX = {"x86_64": 202, "amd64": 202, "aarch64": 98, "arm64": 98}.get(platform.machine().lower())
_FUTEX = sys.platform.startswith("linux") and _SYS_FUTEX is not None
_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")


def sync_words() -> np.ndarray:
    """A fresh barrier state (all zero)."""
    return np.zeros(SYNC_WORDS, np.int32)


def _word(context, builder, array_type, array, index):
    return cgutils.get_item_pointer(context, builder, array_type, context.make_array(array_type)(context, builder,
                                                                                                  array), [index])


@intrinsic
def atomic_add(typingctx, words, index, value):
    """words[index] += value atomically; returns the value before."""
    def codegen(context, builder, signature, args):
        pointer = _word(context, builder, signature.args[0], args[0], args[1])
        return builder.atomic_rmw("add", pointer, args[2], "seq_cst")
    return types.int32(words, index, types.int32), codegen


@intrinsic
def atomic_load(typingctx, words, index):
    """words[index], read atomically."""
    def codegen(context, builder, signature, args):
        pointer = _word(context, builder, signature.args[0], args[0], args[1])
        return builder.load_atomic(pointer, "seq_cst", 4)
    return types.int32(words, index), codegen


@intrinsic
def cpu_relax(typingctx):
    """x86's ``pause`` (a spinning thread leaves the core's resources to its sibling); nothing elsewhere."""
    def codegen(context, builder, signature, args):
        if _X86:
            builder.call(cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), []),
                                                        "llvm.x86.sse2.pause"), [])
        return context.get_dummy_value()
    return types.void(), codegen


@intrinsic
def _sleep_call(typingctx, words, index, operation, value):
    """Linux: futex(&words[index], operation, value); elsewhere sched_yield()."""
    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        if not _FUTEX:
            yield_ = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(32), []), "sched_yield")
            builder.call(yield_, [])
            return context.get_dummy_value()
        pointer = _word(context, builder, signature.args[0], args[0], args[1])
        syscall = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i64, [i64], var_arg=True), "syscall")
        zero = ir.Constant(i64, 0)
        builder.call(syscall, [ir.Constant(i64, _SYS_FUTEX), builder.ptrtoint(pointer, i64), args[2],
                               builder.sext(args[3], i64), zero, zero, zero])
        return context.get_dummy_value()
    return types.void(words, index, types.int64, types.int32), codegen


@numba.njit(cache=True, inline="always")
def barrier(words, threads, spin):
    """Wait until all ``threads`` of the region have arrived: poll ``spin`` times, then sleep."""
    if threads == 1:
        return
    generation = atomic_load(words, GENERATION)
    if atomic_add(words, ARRIVED, 1) == threads - 1:  # the last one: open the next generation
        atomic_add(words, ARRIVED, -threads)
        atomic_add(words, GENERATION, 1)
        if atomic_load(words, SLEEPERS) > 0:
            _sleep_call(words, GENERATION, _FUTEX_WAKE, 2147483647)
        return
    for _ in range(spin):
        if atomic_load(words, GENERATION) != generation:
            return
        cpu_relax()
    # Counted as a sleeper before the last look: the last arrival either sees the count and wakes
    # everyone, or opened the generation before that look (both sequentially consistent).
    atomic_add(words, SLEEPERS, 1)
    while atomic_load(words, GENERATION) == generation:
        _sleep_call(words, GENERATION, _FUTEX_WAIT, generation)  # returns at once if it changed
    atomic_add(words, SLEEPERS, -1)
