"""The regression suite (cosim/regression/suite.toml) against its committed goldens."""

from cosim import regress


def test_tracker_metrics_have_not_got_worse():
    checks = regress.run_suite()
    failures = [c for c in checks if not c.ok]
    assert not failures, "\n" + "\n".join(regress.table(checks))
    assert {c.case for c in checks} == {c["name"] for c in regress.load_suite()[0]}
