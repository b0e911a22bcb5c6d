"""The parameter-file reader: every section read as em_read.m reads it (round trip, the counts'
layout), and a malformed file refused with one line naming the file, the section and what is
wrong."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cosim.scenario import ScenarioError
from cosim.traffic.model import ModelFileError, model_text, parse_model, read_model

from .synthetic import synthetic_model


def test_a_written_model_reads_back_the_same(model_file):
    m0, m = synthetic_model(), read_model(model_file)
    assert m.initial.labels == m0.initial.labels and m.transition.labels[-1] == \
        "\\dot \\psi(t+1)"
    for a, b in zip(m.initial.counts + m.transition.counts[7:],
                    m0.initial.counts + m0.transition.counts[7:], strict=True):
        assert np.array_equal(a, b)
    assert m.transition.counts[:7] == (None,) * 7
    assert np.array_equal(m.resample_rates, m0.resample_rates)
    assert m.temporal_map == ((4, 7), (5, 8), (6, 9))
    assert m.zero_bins == (None, None, None, None, 2, 3, 3)  # the bins straddling 0
    assert m.boundaries[0] is None and list(m.boundaries[2]) == [500, 1200, 3000, 5000, 12500]
    assert model_text(m) == model_text(m0)


def test_the_counts_are_laid_out_column_by_column_first_parent_fastest():
    """em_read's array2cells: per variable, per parent configuration (asub2ind: the first
    parent's bin fastest), its r counts; a hand-made two-variable file shows it."""
    text = "\n".join([
        "# labels_initial", '"X", "Y"', "# G_initial", "0 1", "0 0", "# r_initial", "2 3",
        "# N_initial", "5 7  1 2 3  4 5 6",
        "# labels_transition", '"X", "Y(t)", "Y(t+1)"', "# G_transition", "0 0 1", "0 0 1",
        "0 0 0", "# r_transition", "2 3 3", "# N_transition", " ".join(str(i) for i in range(18)),
        "# boundaries", "*", "0 1 2 3", "# resample_rates", "0 0.5", ""])
    m = parse_model(text, "hand.txt")
    assert m.initial.counts[0].tolist() == [[5], [7]]
    assert m.initial.counts[1].tolist() == [[1, 4], [2, 5], [3, 6]]  # column = X's bin
    assert m.transition.counts[2].shape == (3, 6)  # parents X (2) and Y(t) (3)
    assert m.transition.counts[2][:, 1].tolist() == [3, 4, 5]  # X = 1, Y(t) = 0
    assert list(m.transition.strides(2)) == [1, 2]


GOOD = model_text(synthetic_model())


def broken(find, replace, count=1):
    assert find in GOOD, find
    return GOOD.replace(find, replace, count)


CASES = [
    ("no section", lambda: GOOD.replace("# resample_rates", "# resample_rate"),
     r"unknown section '# resample_rate'"),
    ("missing", lambda: GOOD.split("# boundaries")[0], r"no '# boundaries' section"),
    ("twice", lambda: GOOD + "# r_initial\n4 4 4 8 5 7 7\n", r"'# r_initial' appears twice"),
    ("count", lambda: broken("# N_initial\n", "# N_initial\n1 "), r"N_initial: 146517 counts; "
     r"the graph and cardinalities need 146516"),
    ("number", lambda: broken("# r_initial\n4 ", "# r_initial\nfour "),
     r"r_initial: 'four' is not a number"),
    ("label", lambda: broken('"G", ', "G, "), r"labels_initial: 'G' is not a quoted label"),
    ("cycle", lambda: broken("# G_initial\n0 1 1 1 1 1 1 \n0 0 1",
                             "# G_initial\n0 1 1 1 1 1 1 \n1 0 1"), r"G_initial: the graph has a "
     r"cycle"),
    ("graph", lambda: broken("# G_initial\n0 1 1 1 1 1 1 ", "# G_initial\n0 1 2 1 1 1 1 "),
     r"G_initial: row 1 is '0 1 2 1 1 1 1'; allowed: 7 zeros and ones"),
    ("edges", lambda: broken("0 30 60 90", "0 30 20 90"), r"boundaries of v: .*allowed: '\*' "
     r"or 9 increasing edges"),
    ("rates", lambda: broken("# resample_rates\n0 0 0 0.01", "# resample_rates\n0 0 0 1.5"),
     r"resample_rates: .*allowed: probabilities per second in \[0, 1\]"),
    ("negative", lambda: broken("# N_transition\n", "# N_transition\n-1 "), r"N_transition: a "
     r"count is negative"),
    ("next", lambda: broken('"\\dot \\psi(t+1)"', '"\\dot \\psi(t+2)"'), r"has no "
     r"'\\\\dot \\\\psi\(t\+1\)'"),
]


@pytest.mark.parametrize("name,text,message", CASES, ids=[c[0] for c in CASES])
def test_a_malformed_file_is_refused_in_one_line_naming_it(tmp_path, name, text, message):
    path = tmp_path / "bad.txt"
    path.write_text(text())
    with pytest.raises(ModelFileError) as exc:
        read_model(path)
    msg = str(exc.value)
    assert isinstance(exc.value, ScenarioError)  # bad input: exit status 2 in the CLI
    assert "\n" not in msg and msg.startswith(str(path)), msg
    assert re.search(message, msg), msg


def test_files_that_are_not_models(tmp_path):
    with pytest.raises(ModelFileError, match="no such file"):
        read_model(tmp_path / "none.txt")
    with pytest.raises(ModelFileError, match="not a regular file"):
        read_model(tmp_path)
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ModelFileError, match="not text"):
        read_model(tmp_path / "bin.txt")
    (tmp_path / "empty.txt").write_text("")
    with pytest.raises(ModelFileError, match="no '# labels_initial' section"):
        read_model(tmp_path / "empty.txt")
