"""python -m dpm4d_torch.bench: the entry point and the pipeline benchmark's model arguments."""

import pytest

from dpm4d_torch import bench
from dpm4d_torch.benchmarks import pipeline


def test_unknown_benchmark_is_refused(capsys):
    assert bench.main(["no_such_bench"]) == 2
    assert "no_such_bench" in capsys.readouterr().err


def test_lists_the_benchmarks(capsys):
    assert bench.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(n in out for n in ("pipeline", "detect", "features", "kinematics"))


def test_checkpoints_of_the_wrong_kind_name_the_argument(pose_release, tmp_path):
    parse = str(pose_release / "v1.4" / "PARSE_model.mat")  # a 26-part RGB model
    with pytest.raises(ValueError, match="RGBD10.*26-part RGB model, expected 10-part RGB-D"):
        pipeline._load_trained([parse, parse])
    with pytest.raises(ValueError, match="RGB26: checkpoint: no such file"):
        pipeline._load_trained([str(tmp_path / "missing.pt"), parse])
    with pytest.raises(ValueError, match="RGBD10: checkpoint: no such file"):
        pipeline._load_trained([parse, str(tmp_path / "missing.pt")])


@pytest.mark.parametrize("name", ["pipeline", "kinematics", "detect"])
@pytest.mark.parametrize("value, message", [
    ("gpu", "--device: expected cpu, auto, cuda or cuda:N, got 'gpu'"),
    ("cuda:5", "--device: cuda:5 was asked for, but"),
])
def test_a_bad_device_is_refused_before_work(capsys, name, value, message):
    assert bench.main([name, "--device", value]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""


def test_kinematics_on_a_device(capsys, device):
    argv = ["kinematics", "--frames", "8", "--repeats", "1", "--scene", "2", "--videos", "0", "--temporal", "0"]
    assert bench.main(argv + ["--device", str(device)]) == 0
    out = capsys.readouterr().out
    assert f"device {device}" in out and "lifting, 2 synthetic frames" in out


def test_pipeline_on_a_device(capsys, device):
    assert bench.main(["pipeline", "--repeats", "1", "--detections", "3", "--device", str(device)]) == 0
    out = capsys.readouterr().out
    assert f"float32 on {device}" in out and "10-part RGB-D" in out


def test_segmentation_compares_a_changed_setting_in_the_same_run(capsys):
    from dpm4d_torch.benchmarks import segmentation

    args = ["--source", "scenes", "--subjects", "1", "--videos", "1", "--frames", "2", "--repeats", "1"]
    assert segmentation.main(args + ["--compare", "cut_regions=false"]) == 0
    out = capsys.readouterr().out
    assert "with cut_regions=False: mask IoU median" in out and "default / this:" in out
    for bad, said in (("no_such=1", "KEY one of"), ("cut_regions", "KEY=VALUE"), ("cut_regions=2", "cut_regions")):
        with pytest.raises(SystemExit) as e:
            segmentation.main(args + ["--compare", bad])
        assert e.value.code == 2 and said in capsys.readouterr().err


def test_kernels_times_another_build_beside_the_others(capsys):
    """--library NAME=PATH: a further build of one kernel, timed in the same run and checked
    for the same answers (here the native build once more, under another name)."""
    from dpm4d_torch import _c_kernels as ck
    from dpm4d_torch.benchmarks import kernels

    try:
        lib = ck.native_library("window_dt", ck.sources("window_dt"))
    except (RuntimeError, OSError) as e:
        pytest.skip(f"no C compiler here ({e})")
    assert kernels.main(["--kernels", "window_dt", "--repeats", "1", "--library", f"again={lib}"]) == 0
    out = capsys.readouterr().out
    assert "window_dt (answers bit-identical across builds)" in out
    assert "again      wall" in out and "x native" in out


@pytest.mark.parametrize("argv, said", [
    (["--library", "no_equals_sign"], "--library: names a build of one kernel"),
    (["--kernels", "window_dt", "--library", "no_equals_sign"], "--library: expected NAME=PATH, got 'no_equals_sign'"),
    (["--kernels", "window_dt", "--library", "old=/no/such/lib.so"], "--library old=/no/such/lib.so: not a loadable build"),
])
def test_kernels_refuses_a_bad_library_before_work(capsys, argv, said):
    from dpm4d_torch.benchmarks import kernels

    with pytest.raises(SystemExit) as e:
        kernels.main(argv)
    captured = capsys.readouterr()
    assert e.value.code == 2 and said in captured.err and "medians" not in captured.out


@pytest.mark.parametrize("args, message", [
    (["--active", "1.5"], "--active: expected a share in [0, 1], got 1.5"),
    (["--repeats", "0"], "--repeats: expected a positive integer, got 0"),
])
def test_train_bench_refuses_bad_arguments_before_work(capsys, args, message):
    with pytest.raises(SystemExit) as e:
        bench.main(["train"] + args)
    assert e.value.code == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""
