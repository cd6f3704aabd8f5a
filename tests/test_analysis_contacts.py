"""What counts as a contact (issue 23 item 4): Delta z under stricter contact rules, the weakest contacts."""

import numpy as np
import pytest

from pipeline.analysis.contacts import contact_threshold_sensitivity, delta_z_at_threshold, weak_contact_distribution
from pipeline.errors import JamrheoWarning
from pipeline.jamming import make_packing
from pipeline.packing import describe_packing


@pytest.fixture(scope="module")
def packings():
    return {p: [make_packing(64, p, seed=3, distribution="polydisperse")] for p in (1e-2, 1e-3)}


def test_the_datasets_rule_reproduces_describe_packing_and_stricter_rules_only_remove(packings):
    r = contact_threshold_sensitivity(packings)
    for a, p in enumerate(r.table["pressure"].values):
        ref = describe_packing(packings[p][0])["delta_z"]
        assert r.table["delta_z"].values[0, a] == pytest.approx(ref, abs=1e-12)
        overlap_rules = [i for i, rule in enumerate(r.rules) if rule.startswith("overlap")]
        dz = r.table["delta_z"].values[overlap_rules, a]
        assert np.all(np.diff(dz[np.isfinite(dz)]) <= 1e-12)        # a higher threshold never adds contacts
    assert r.largest_change.value >= 0
    # harmonic contacts: force > f <f> is overlap > f <delta>
    i_force = r.rules.index("force > 0.001 <f>")
    i_over = r.rules.index("overlap > 0.001 <delta>")
    assert np.array_equal(r.table["delta_z"].values[i_force], r.table["delta_z"].values[i_over])


def test_a_threshold_above_every_overlap_leaves_no_backbone(packings):
    pk = packings[1e-2][0]
    ov, gaps, mean = weak_contact_distribution(pk)
    assert np.all(ov > 0) and np.all(gaps > 0) and mean > 0
    assert np.all(np.diff(ov) >= 0) and np.all(np.diff(gaps) >= 0)
    from pipeline.packing import contact_state, validate_geometry
    st = contact_state(*validate_geometry(pk.position, pk.radius, pk.box_length))
    dz, n_prime = delta_z_at_threshold(st.i, st.j, st.overlap, 64, 10 * float(st.overlap.max()))
    assert n_prime == 0 and np.isnan(dz)
    # just below the smallest backbone overlap nothing changes
    dz0, _ = delta_z_at_threshold(st.i, st.j, st.overlap, 64, 0.0)
    dz1, _ = delta_z_at_threshold(st.i, st.j, st.overlap, 64, 0.999 * ov[0] * mean)
    assert dz1 == dz0


def test_a_sample_packing_of_another_plan_is_never_used_and_is_remade_from_the_task(tiny_study, tmp_path):
    """A committed sample made by an earlier plan (another protocol, seed) is stale without the task files.

    The sample of (N, p, index 0) made by a different seed carries another task key: with ``make=False``
    it is left out, with ``make=True`` it is replaced by the plan's own packing, which is the study's.
    """
    import shutil

    from pipeline.analysis.contacts import sample_packings, sample_path
    from pipeline.packing_io import read_packing, write_packing
    from pipeline.tasks import plan_tasks

    cfg, root, _ = tiny_study
    task = next(t for t in plan_tasks(cfg) if t.kind == "packing" and t.labels["packing"] == 0)
    study = tmp_path / "tiny"   # a checkout of the study: merged data and samples, no task files
    stale = make_packing(cfg.ensemble.n_particles, task.labels["pressure"], seed=12345)
    stale.meta.update(task_key="made-by-an-earlier-plan")
    path = sample_path(study, cfg.ensemble.n_particles, task.labels["pressure"])
    path.parent.mkdir(parents=True)
    write_packing(stale, path)

    with pytest.warns(JamrheoWarning, match="does not belong to task"):
        kept = sample_packings(cfg, tmp_path, make=False)
    assert task.labels["pressure"] not in kept.get(cfg.ensemble.n_particles, {})

    with pytest.warns(JamrheoWarning, match="does not belong to task"):
        made = sample_packings(cfg, tmp_path, make=True)[cfg.ensemble.n_particles][task.labels["pressure"]]
    own = read_packing(root / "tiny" / task.relpath)
    np.testing.assert_array_equal(made.position, own.position)
    assert read_packing(path).meta["task_key"] == task.key
    shutil.rmtree(study)
