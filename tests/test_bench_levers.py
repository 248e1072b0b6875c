"""The cost levers' model variants (benchmarks/gpu_levers.py) as the stand-up
reliability benchmark plays them: each variant's MJCF carries its lever and
nothing else, and a variant that does not exist is one line."""

import mujoco
import numpy as np
import pytest

from benchmarks import standup_reliability
from benchmarks.gpu_levers import VARIANTS, variant_xml
from mjx_standup.sim.base import load_model


@pytest.mark.parametrize(
    "name, options",
    [("f32", (4, 8, 18)), ("f32-solver2", (2, 4, 18)), ("f32-nopairs", (4, 8, 0))],
)
def test_a_variants_model_changes_its_lever_only(name, options):
    base = load_model()
    m = mujoco.MjModel.from_xml_path(variant_xml(VARIANTS[name]))
    assert (m.opt.iterations, m.opt.ls_iterations, m.npair) == options
    assert (m.nq, m.nv, m.nu, m.ngeom) == (base.nq, base.nv, base.nu, base.ngeom)
    assert m.opt.timestep == base.opt.timestep
    # MjSpec's XML rounds sizes and inertias to about 7 digits.
    np.testing.assert_allclose(m.geom_size, base.geom_size, rtol=1e-5)
    np.testing.assert_allclose(m.body_inertia, base.body_inertia, rtol=1e-5)
    np.testing.assert_array_equal(m.body_mass, base.body_mass)


def test_an_unknown_variant_is_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        standup_reliability.main(["--variant", "f32-warp"])
    assert "unknown variant 'f32-warp'" in str(e.value)
    assert "f32-solver2" in str(e.value)


def test_a_contact_cap_variant_carries_its_cap_and_its_step():
    for name, cap in (("f32-dt5-maxcon16", 16), ("f32-dt5-maxcon24", 24)):
        m = mujoco.MjModel.from_xml_path(variant_xml(VARIANTS[name]))
        assert m.nnumeric == 1 and m.numeric_data.tolist() == [float(cap)]
        assert m.opt.timestep == 0.005 and m.npair == load_model().npair
    assert load_model(variant_xml(VARIANTS["f32-dt5"])).nnumeric == 0


def test_the_solver_variants_change_the_solver_or_the_cone_only():
    base = load_model()
    assert (base.opt.solver, base.opt.cone) == (
        mujoco.mjtSolver.mjSOL_NEWTON,
        mujoco.mjtCone.mjCONE_PYRAMIDAL,
    )
    cg = mujoco.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-cg"]))
    assert (cg.opt.solver, cg.opt.cone) == (
        mujoco.mjtSolver.mjSOL_CG,
        mujoco.mjtCone.mjCONE_PYRAMIDAL,
    )
    el = mujoco.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-elliptic"]))
    assert (el.opt.solver, el.opt.cone) == (
        mujoco.mjtSolver.mjSOL_NEWTON,
        mujoco.mjtCone.mjCONE_ELLIPTIC,
    )
    for m in (cg, el):
        assert m.numeric_data.tolist() == [16.0] and m.npair == base.npair
        assert m.opt.iterations == base.opt.iterations


def test_a_pair_cap_variant_carries_both_caps():
    m = mujoco.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-maxpairs2"]))
    names = [m.numeric(i).name for i in range(m.nnumeric)]
    caps = dict(zip(names, m.numeric_data.tolist()))
    assert caps == {"max_contact_points": 16.0, "max_geom_pairs": 2.0}


def test_the_cap_without_pairs_variant_drops_the_pairs_and_keeps_the_cap():
    m = mujoco.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-nopairs"]))
    assert m.npair == 0 and load_model().npair == 18
    assert m.numeric_data.tolist() == [16.0]
    assert (m.ngeom, m.opt.iterations) == (load_model().ngeom, 4)


def test_a_variant_item_may_name_its_robots_and_bad_items_are_one_line():
    from benchmarks.gpu_levers import main, variant_batch

    assert variant_batch("f32-maxcon16", 4096) == ("f32-maxcon16", 4096)
    assert variant_batch("f32-maxcon16@16384", 4096) == ("f32-maxcon16", 16384)
    for bad, words in (
        ("f32-warp@8", "unknown variant 'f32-warp'"),
        ("f32@0", "count >= 1"),
        ("f32@many", "count >= 1"),
    ):
        with pytest.raises(SystemExit, match=words):
            variant_batch(bad, 4096)
    # A bad item stops the run before anything is compiled or written.
    with pytest.raises(SystemExit, match="f32-warp"):
        main(["--variants", "f32,f32-warp", "--out", "/nonexistent/x.jsonl"])


def test_the_pair_condim_friction_loss_and_sensor_variants_change_that_only():
    import mujoco as mj

    base = load_model()
    cd1 = mj.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-paircondim1"]))
    assert set(cd1.pair_dim) == {1} and set(base.pair_dim) == {3}
    assert set(cd1.geom_condim) == set(base.geom_condim) == {3}  # the floor's stays
    nfl = mj.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-nofrictionloss"]))
    assert base.dof_frictionloss.max() > 0 and nfl.dof_frictionloss.max() == 0
    ns = mj.MjModel.from_xml_path(variant_xml(VARIANTS["f32-maxcon16-nosensor"]))
    bit = int(mj.mjtDisableBit.mjDSBL_SENSOR)
    assert ns.opt.disableflags & bit and not base.opt.disableflags & bit
    assert ns.opt.disableflags & ~bit == base.opt.disableflags  # eulerdamp stays off
    for m in (cd1, nfl, ns):
        assert m.numeric_data.tolist() == [16.0] and m.npair == base.npair
