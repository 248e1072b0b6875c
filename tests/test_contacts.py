"""MJX's contact cap (C.MJX_MAX_CONTACTS, sim.base.load_model): what it changes in
the model, and the physical fact it rests on, that no more contacts touch at once
than it keeps (counted on MuJoCo C, which lists only the contacts that touch)."""

import math

import mujoco
import numpy as np
import pytest

from mjx_standup.sim import constants as C
from mjx_standup.sim.base import load_model
from mjx_standup.sim.cpu_batch import contacts_setting, make_env, mjx_contacts


def _arrays(model):
    out = {}
    for name in dir(model):
        if name.startswith("_") or "numeric" in name or name == "names_map":
            continue
        value = getattr(model, name, None)
        if isinstance(value, np.ndarray):
            out[name] = value
    return out


@pytest.mark.parametrize("cap", [0, 5, C.MJX_MAX_CONTACTS])
def test_the_cap_changes_nothing_but_mjx_numeric(cap):
    from mujoco import mjx

    plain = mujoco.MjModel.from_xml_path(str(C.MODEL_XML))
    capped = load_model(None, None, cap)
    a, b = _arrays(plain), _arrays(capped)
    assert a.keys() == b.keys() and len(a) > 100
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert capped.opt.timestep == plain.opt.timestep
    slots = mjx.make_data(capped)._impl.contact.dist.shape[-1]
    every = mjx.make_data(plain)._impl.contact.dist.shape[-1]
    assert every == 71 and slots == (cap or every)


def test_the_cap_replaces_a_model_files_own(tmp_path):
    spec = mujoco.MjSpec.from_file(str(C.MODEL_XML))
    num = spec.add_numeric()
    num.name, num.data = "max_contact_points", [8.0]
    spec.compile()
    path = tmp_path / "capped.xml"
    path.write_text(spec.to_xml())
    assert load_model(path).numeric_data.tolist() == [8.0]  # the file's own
    assert load_model(path, None, 20).numeric_data.tolist() == [20.0]
    assert load_model(path, None, 0).nnumeric == 0


def test_no_more_contacts_touch_than_the_cap_keeps():
    """Perturbed robots (±5° joints) on MuJoCo C: the scripted stand-up, then
    random actions (falls, odd postures). Supine on the floor the robot touches
    it in several places, so the counting counts; the most at once stays below
    the cap (the full count, 256 robots, is benchmarks/contact_counts.py's)."""
    from benchmarks import contact_counts

    r = contact_counts.main(
        ["--robots", "16", "--actions", "10", "--stride", "4", "--noise-deg", "5"]
    )
    for part in ("scripted", "random"):
        assert r[part]["states"] > 1000
        assert 4 <= r[part]["max"] < C.MJX_MAX_CONTACTS, (part, r[part])
    assert r["scripted"]["percentiles"][50] >= 4  # lying, then standing on two feet


def test_environments_take_the_setting_and_run_files_can_name_it(monkeypatch):
    monkeypatch.delenv("MJX_STANDUP_MJX_CONTACTS", raising=False)
    assert contacts_setting() == C.MJX_MAX_CONTACTS
    monkeypatch.setenv("MJX_STANDUP_MJX_CONTACTS", "0")
    env = make_env("mjx")
    assert env.max_contacts == 0 and mjx_contacts(env) == 0
    assert env.mx.nnumeric == 0
    assert mjx_contacts(make_env("mujoco")) is None
    monkeypatch.setenv("MJX_STANDUP_MJX_CONTACTS", "24")
    assert make_env("mjx").mx.nnumeric == 1 and contacts_setting() == 24
    for bad in (-1, "many", 1.5):
        with pytest.raises(ValueError, match="whole number >= 0"):
            contacts_setting(bad)
    assert math.isclose(load_model(None, 0.005, 16).opt.timestep, 0.005)


_PLATES = """<mujoco><worldbody><geom type="plane" size="5 5 .1" pos="0 0 -1"/>
<body><freejoint/><geom type="box" size="1 1 .01"/></body>
<body pos="2.1 0 0"><freejoint/><geom type="box" size="1 1 .01"/></body>
<body pos=".95 .95 .059"><freejoint/><geom type="box" size=".05 .05 .05"/></body>
</worldbody>%s</mujoco>"""


def _mjx_touching(cap: int) -> set[tuple[int, int]]:
    """The geom pairs MJX's collision finds touching under max_geom_pairs=cap."""
    import jax
    from mujoco import mjx

    custom = f'<custom><numeric name="max_geom_pairs" data="{cap}"/></custom>'
    m = mujoco.MjModel.from_xml_string(_PLATES % custom)
    mx, dx = mjx.put_model(m), mjx.make_data(m)
    dx = jax.jit(lambda mx, dx: mjx.collision(mx, mjx.kinematics(mx, dx)))(mx, dx)
    c = dx._impl.contact
    return {
        tuple(sorted(map(int, g)))
        for g, dist in zip(np.asarray(c.geom), np.asarray(c.dist))
        if dist < 0
    }


def test_the_broad_phase_rank_is_the_cap_mjx_needs():
    """Two 2 m plates 10 cm apart and a 10 cm cube on a corner of the first: by
    bounding spheres the plates (not touching) are nearest, the touching
    plate–cube pair second. contact_counts ranks it 2, and MJX itself loses that
    contact with max_geom_pairs=1 and keeps it with 2; the floor's group is not
    culled, so it is not ranked."""
    from benchmarks.contact_counts import pair_groups, worst_ranks

    m = mujoco.MjModel.from_xml_string(_PLATES % "")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    groups = pair_groups(m)
    assert list(groups) == ["BOX-BOX"]
    assert sorted(map(tuple, groups["BOX-BOX"].tolist())) == [(1, 2), (1, 3), (2, 3)]
    touching = {
        (int(d.contact.geom1[i]), int(d.contact.geom2[i])) for i in range(d.ncon)
    }
    assert touching == {(1, 3)}
    assert worst_ranks(m, d, groups) == {"BOX-BOX": 2}
    assert _mjx_touching(1) == set() and _mjx_touching(2) == {(1, 3)}
    d.qpos[14:17] = (0.3, 0.3, 0.5)  # lift the cube: nothing of the group touches
    mujoco.mj_forward(m, d)
    assert worst_ranks(m, d, groups) == {"BOX-BOX": 0}
