"""A Lyapunov map stored in chunks: Ctrl-C keeps the finished chunks, the rerun computes only the rest and gives
the map of one uninterrupted batch bit for bit (the affine engine: a member does not depend on its chunk), and a
folder holding another map's chunks is refused before anything runs."""

import numpy as np
import pytest

import rattlejax as rj
import rattlejax._dynamics.lyapunov as lyap
from rattlejax._dynamics.map_chunks import MapInterrupted, default_chunk_size

BASE = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
# a chaotic corner (zeta = 1e-3, where the last bit of a member decides its trajectory) and damped members
MAP = dict(eta=[4.0, 20.0], zeta=[1e-3, 1e-2, 5e-2], duration=120, unit="mesh", transient=24, k=2)


def test_default_chunks_are_whole_rows():
    assert default_chunk_size(63, 9) == 9 and default_chunk_size(6, 3) == 3 and default_chunk_size(1000, 7) == 63


def test_an_interrupted_map_keeps_its_chunks_and_resumes_to_the_uninterrupted_map(tmp_path, monkeypatch):
    # one batch, no store: each zeta group holds both etas, where a chunk's groups hold one member each (a group
    # of one runs as two copies, so the chaotic zeta = 1e-3 members come out the same bit for bit: they differed
    # by 6e-4 when a lone member compiled into other code)
    whole = rj.lyapunov_map(BASE, **MAP)
    store = tmp_path / "chunks"
    real, calls = lyap._run_points, []

    def ctrl_c_in_the_second_chunk(*args):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(lyap, "_run_points", ctrl_c_in_the_second_chunk)
    with pytest.raises(MapInterrupted, match="1 of 2 chunks are kept"):
        rj.lyapunov_map(BASE, **MAP, store=store)
    assert sorted(p.name for p in store.glob("chunk_*.npz")) == ["chunk_00000.npz"]
    computed = []
    monkeypatch.setattr(lyap, "_run_points", lambda *a: computed.append(1) or real(*a))
    resumed = rj.lyapunov_map(BASE, **MAP, store=store)
    assert len(computed) == 1  # the kept chunk is read back, not recomputed
    for name in ("exponents", "stderr", "running", "block_exponents", "success"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(whole, name), err_msg=name)
    assert resumed.engine == "affine" and resumed.time_unit == "t*" and resumed.exponents.shape == (2, 3, 2)
    # Liouville in every member: the chunks hold real exponents, not a copy of one
    np.testing.assert_allclose(resumed.exponents.sum(-1), -2 * np.broadcast_to(MAP["zeta"], (2, 3)), atol=1e-10)
    # another map (another duration) in the same folder is refused before anything runs
    monkeypatch.setattr(lyap, "_run_points", lambda *a: pytest.fail("computed"))
    with pytest.raises(ValueError, match="holds 2 chunk"):
        rj.lyapunov_map(BASE, **{**MAP, "duration": 132}, store=store)
