"""The solver runs its linear algebra on one OpenBLAS thread and gives the caller's setting back."""
import numpy as np
import pytest

from video_animation_studio.solver import blas
from video_animation_studio.solver import FeatureSet, solve_frame
from video_animation_studio.solver.rigid import fit_pose
from video_animation_studio.solver.geometry import Camera, Pose
from video_animation_studio.solver.sequence import solve_sequence
from skeleton_scenes import pose_features, stick_camera, stick_figure, stick_pose


@pytest.fixture
def two_threads():
    """OpenBLAS set to two threads for the test whatever the machine has, put back after."""
    if blas.blas_threads() is None:
        pytest.skip("this numpy does not use OpenBLAS, so there is no thread count to manage")
    before = blas.blas_threads()
    blas._library()[1](2)
    yield
    blas._library()[1](before)


def test_a_sequence_solves_on_one_thread_and_restores_the_count(two_threads):
    sk = stick_figure()
    camera, cfa = stick_camera()
    rng = np.random.default_rng(3)
    pose = stick_pose(sk, rng)
    sets = [pose_features(sk, pose, camera, cfa, "joints", noise_px=0.5, seed=k, frame=k) for k in (1, 2, 3)]
    fs = FeatureSet(*(np.concatenate([getattr(s, f) for s in sets]) for f in FeatureSet.__dataclass_fields__))
    seen = []
    result = solve_sequence(sk, camera, cfa, fs, initial=pose, progress=lambda done, total: seen.append(blas.blas_threads()))
    assert result.solved.all()
    assert seen == [1, 1, 1]
    assert blas.blas_threads() == 2


def test_the_count_is_restored_when_the_solver_raises(two_threads):
    sk = stick_figure()
    camera, cfa = stick_camera()
    with pytest.raises(ValueError):
        solve_frame(sk, camera, cfa, pose_features(sk, sk.rest_pose(), camera, cfa, "joints", frame=1), prior_scale=-1.0)
    assert blas.blas_threads() == 2


def test_a_rigid_fit_leaves_the_count_as_it_found_it(two_threads):
    camera = Camera(1000.0, image_size=(640, 480))
    X = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3], [0.3, 0.3, 0.1]], float)
    t = np.array([0.0, 0.0, 4.0])
    uv = camera.focal_px * (X[:, :2] + t[:2]) / (X[:, 2:] + t[2]) + camera.principal_px
    fit = fit_pose(camera, Pose(np.eye(3), t + [0.05, 0.0, 0.2]), points=(X, uv))
    assert fit.status == "converged"
    assert blas.blas_threads() == 2


def test_the_switch_holds_inside_nested_calls_and_comes_back_after_an_error(two_threads):
    seen = []

    @blas.single_threaded
    def inner():
        seen.append(("inner", blas.blas_threads()))

    @blas.single_threaded
    def outer(fail):
        seen.append(("outer", blas.blas_threads()))
        inner()
        seen.append(("after inner", blas.blas_threads()))
        if fail:
            raise ValueError("bad input")

    outer(False)
    assert seen == [("outer", 1), ("inner", 1), ("after inner", 1)] and blas.blas_threads() == 2
    with pytest.raises(ValueError):
        outer(True)
    assert blas.blas_threads() == 2


def test_every_public_solver_call_is_switched():
    from video_animation_studio.solver import rigid, sequence, strategy

    # A decorated function runs the decorator's wrapper code (the switch), whatever it wraps.
    for function in (rigid.fit_pose, rigid.fit_pose_batch, strategy.solve_frame, strategy.flip_bone, sequence.solve_sequence):
        assert function.__code__ is blas.single_threaded(lambda: None).__code__, function.__name__
