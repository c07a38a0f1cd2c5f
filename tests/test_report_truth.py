"""The truth log as the report reads it: a last row cut short is left out, a whole one is not."""

import numpy as np

from groundstation.report import read_truth


def test_a_truth_log_cut_short_in_its_last_row_reads_without_that_row(tmp_path):
    path = tmp_path / "truth.csv"
    path.write_text("t_mono_s,x_m,armed\n1.0,0.5,1\n1.1,0.6,1\n1.2,0.7")  # the writer was still writing
    truth = read_truth(path)
    np.testing.assert_array_equal(truth["t_mono_s"], [1.0, 1.1])
    np.testing.assert_array_equal(truth["x_m"], [0.5, 0.6])
    path.write_text("t_mono_s,x_m,armed\n1.0,0.5,1\n1.1,0.6,1\n1.2,0.7,")
    assert len(read_truth(path)["t_mono_s"]) == 2
    path.write_text("t_mono_s,x_m,armed\n1.0,0.5,1\n1.1,0.6,0\n")
    np.testing.assert_array_equal(read_truth(path)["armed"], [1.0, 0.0])
