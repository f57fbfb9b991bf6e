"""Fixtures of the fault-injection suite: a whole rig started node by node, a polling monitor of
its topics and diagnostics, and network namespaces for the two-computer architecture.

Fixtures
--------
``rig`` : callable
    ``rig(experiment='constant', params=None, env=None, prefix=None, envs=None) -> Graph`` on the test's
    domain (``node_procs``); :meth:`Graph.start` starts nodes, :meth:`Graph.kill` SIGKILLs one.
``monitor`` : callable
    ``monitor(streams=STREAMS) -> Monitor``: a probe in the test process polling the graph's
    topics raw (receive stamps from the middleware) and every ``/diagnostics`` status.
``netns`` : callable
    ``netns(impaired=False) -> NetnsPair``: two network namespaces ``a`` and ``b`` joined by a
    veth pair, deleted at teardown even when the test failed; skips the test when
    ``ip netns add`` is not permitted.  ``impaired``: the link will get loss and delay
    (``faultlib.impair``), so when the kernel has no ``netem`` the pair is joined through a
    third namespace where a forwarder can impair it.

The helpers behind them live in ``faultlib.py`` beside this file, put on ``sys.path`` here so the
suite's modules ``import faultlib``.
"""
from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path
from typing import Iterable

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from faultlib import STREAMS, Graph, Monitor, NetnsPair, ip, netem_available  # noqa: E402

_netns_counter = itertools.count()


@pytest.fixture
def rig(node_procs, ros_env, tmp_path):
    """Factory of :class:`Graph` on the test's domain (see the module doc)."""
    def make(experiment: str | None = 'constant', params=None, env=None, prefix=None,
             envs=None) -> Graph:
        return Graph(node_procs, env or ros_env, tmp_path, experiment, params, prefix, envs)
    return make


@pytest.fixture
def monitor(ros_probe):
    """Factory of :class:`Monitor` on the test's domain."""
    def make(streams: Iterable[str] = STREAMS) -> Monitor:
        return Monitor(ros_probe('fault_monitor'), streams)
    return make


@pytest.fixture
def netns():
    """Factory of :class:`NetnsPair`; every pair is deleted at teardown (see the module doc)."""
    pairs: list[NetnsPair] = []

    def make(impaired: bool = False) -> NetnsPair:
        n = next(_netns_counter)
        tag = f'{os.getpid() % 100000}{n}'
        probe = ip('netns', 'add', f'pp{tag}x', check=False)
        if probe.returncode != 0:
            pytest.skip(f'ip netns add is not permitted here: {probe.stderr.strip()}')
        ip('netns', 'delete', f'pp{tag}x', check=False)
        middle = impaired and not netem_available(tag)
        pair = NetnsPair(tag, 100 + (os.getpid() + n) % 150, middle)
        pairs.append(pair)
        pair.create()
        return pair

    try:
        yield make
    finally:
        for pair in pairs:
            pair.delete()
