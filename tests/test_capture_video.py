"""``--capture-video``: the first episode of every evaluation as ``<out>/videos/eval-step<step>.mp4``
(gymnasium's RecordVideo), the same evaluation numbers as without it, and a clear error at
start where videos cannot be made (no moviepy, an environment that does not render)."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from integrations.common.envs.video import VideoUnavailableError, check_video, video_name
from integrations.common.loop import RESUME_MAY_DIFFER
from integrations.sac_ace import SACConfig, main
from tests.user_envs import TINY_FLAGS, EnvPackage

pytestmark = pytest.mark.usefixtures("one_torch_thread")



TINY = [*TINY_FLAGS, "--total-steps", "200", "--eval-every", "100"]


def _frames(path: Path) -> int:
    """The frames of a video as ffmpeg decodes it."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    return int(imageio_ffmpeg.count_frames_and_secs(str(path))[0])


def _episode_frames(path: Path, steps: int) -> bool:
    """Whether the video holds an episode of ``steps`` steps: its reset frame and one per step
    (moviepy may round the clip's length up by one frame: 31 frames at 20 fps decode as 32)."""
    return steps + 1 <= _frames(path) <= steps + 2


def _run(*argv: str) -> str:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        main(list(argv))
    return err.getvalue()


def test_videos_of_evaluations_and_the_same_numbers_without(tmp_path: Path, env_package: EnvPackage) -> None:
    pytest.importorskip("moviepy")
    common = ["--env", env_package.tiny, "--gym-packages", env_package.name, *TINY]
    err = _run(*common, "--capture-video", "--out", str(tmp_path / "video"))
    _run(*common, "--out", str(tmp_path / "plain"))
    videos = sorted((tmp_path / "video" / "videos").iterdir())
    assert [v.name for v in videos] == ["eval-step00000100.mp4", "eval-step00000200.mp4"]
    assert all(v.stat().st_size > 0 for v in videos)
    assert all(_episode_frames(v, 50) for v in videos)  # the reset frame and the 50 steps of the episode
    assert f"video: the first episode of every evaluation (its env), 32x32, to {tmp_path / 'video' / 'videos'}/" in err
    assert (tmp_path / "video" / "eval.csv").read_text() == (tmp_path / "plain" / "eval.csv").read_text()
    assert json.loads((tmp_path / "video" / "config.json").read_text())["capture_video"] is True
    assert not (tmp_path / "plain" / "videos").exists()


def test_an_environment_that_does_not_render_stops_the_run_at_start(tmp_path: Path, env_package: EnvPackage) -> None:
    pytest.importorskip("moviepy")
    out = tmp_path / "run"
    with pytest.raises(VideoUnavailableError, match=r"does not render rgb_array frames \(render modes it declares: \[\]\)"):
        _run("--env", env_package.no_render, "--gym-packages", env_package.name, "--capture-video", "--out", str(out),
             *TINY)
    assert not out.exists()  # before the run wrote anything


def test_without_moviepy_the_run_stops_at_start_saying_what_to_install(tmp_path: Path, env_package: EnvPackage,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    from integrations.common.envs import video

    real = importlib.import_module

    def no_moviepy(name: str, *args: object) -> object:
        if name == "moviepy":
            raise ModuleNotFoundError("No module named 'moviepy'")
        return real(name, *args)

    monkeypatch.setattr(video.importlib, "import_module", no_moviepy)
    out = tmp_path / "run"
    with pytest.raises(VideoUnavailableError, match=r"needs moviepy.*pip install 'ace-plug\[video\]'"):
        _run("--env", env_package.tiny, "--gym-packages", env_package.name, "--capture-video", "--out", str(out), *TINY)
    assert not out.exists()


def test_check_video_names_what_went_wrong() -> None:
    pytest.importorskip("moviepy")

    class Broken:
        render_mode = "rgb_array"
        metadata = {"render_modes": ["rgb_array"]}
        closed = False

        def reset(self, seed: int | None = None) -> None:
            return None

        def render(self) -> object:
            raise RuntimeError("no OpenGL")

        def close(self) -> None:
            Broken.closed = True

    with pytest.raises(VideoUnavailableError, match=r"fails to render \(RuntimeError: no OpenGL\).*MUJOCO_GL"):
        check_video(Broken, "Broken-v0")
    assert Broken.closed  # the throw-away copy is closed whatever happens

    def fails_to_build() -> None:
        raise ValueError("unknown option")

    with pytest.raises(VideoUnavailableError, match=r"cannot be built to render rgb_array frames \(ValueError"):
        check_video(fails_to_build, "X-v0")
    assert video_name(1_000_000) == "eval-step01000000"


def test_resuming_may_switch_videos_on_or_off() -> None:
    assert "capture_video" in RESUME_MAY_DIFFER  # it changes no number of the run
    assert SACConfig().capture_video is False


_MUJOCO = textwrap.dedent('''
    import contextlib, io, sys
    from pathlib import Path
    from integrations.sac_ace import main

    out = Path(sys.argv[1])
    common = ["--env", "HalfCheetah-v5", "--total-steps", "120", "--eval-every", "60", "--eval-episodes", "2",
              "--max-episode-steps", "30", "--hidden", "16", "--batch-size", "16", "--learning-starts", "40",
              "--causal-sample-size", "40", "--causal-interval", "60", "--no-progress", "--threads", "1", "--device",
              "cpu", "--buffer-size", "1000"]
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            main([*common, "--capture-video", "--out", str(out / "video")])
    except Exception as err:
        if type(err).__name__ == "VideoUnavailableError":
            print("UNAVAILABLE", err)
            sys.exit(0)
        raise
    with contextlib.redirect_stdout(io.StringIO()):
        main([*common, "--out", str(out / "plain")])
    print("DONE")
''')


@pytest.mark.slow
def test_mujoco_videos_leave_the_evaluation_numbers_unchanged(tmp_path: Path) -> None:
    """HalfCheetah-v5 rendered off-screen (MUJOCO_GL set by the run where unset), in a process of
    its own: the OpenGL backend MuJoCo loads stays for the life of a process."""
    pytest.importorskip("moviepy")
    pytest.importorskip("mujoco")
    proc = subprocess.run([sys.executable, "-c", _MUJOCO, str(tmp_path)], capture_output=True, text=True, timeout=600,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr[-3000:]
    if proc.stdout.startswith("UNAVAILABLE"):
        pytest.skip(f"no off-screen OpenGL here: {proc.stdout.strip()[:300]}")
    assert "DONE" in proc.stdout
    videos = sorted((tmp_path / "video" / "videos").iterdir())
    assert [v.name for v in videos] == ["eval-step00000060.mp4", "eval-step00000120.mp4"]
    assert all(_episode_frames(v, 30) for v in videos)
    assert (tmp_path / "video" / "eval.csv").read_text() == (tmp_path / "plain" / "eval.csv").read_text()


def test_td3_and_drm_state_runs_record_too_and_drm_pixels_refuses_at_start(tmp_path: Path,
                                                                          env_package: EnvPackage) -> None:
    pytest.importorskip("moviepy")
    from integrations import drm_ace, td3_ace

    common = ["--env", env_package.tiny, "--gym-packages", env_package.name, "--capture-video", *TINY]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        td3_ace.main([*common, "--out", str(tmp_path / "td3")])
        drm_ace.main([*common, "--obs", "state", "--out", str(tmp_path / "drm")])
    for run in ("td3", "drm"):
        videos = sorted((tmp_path / run / "videos").iterdir())
        assert [v.name for v in videos] == ["eval-step00000100.mp4", "eval-step00000200.mp4"], run
        assert all(_episode_frames(v, 50) for v in videos), run
    with pytest.raises(VideoUnavailableError, match="--capture-video records --obs state runs"):
        drm_ace.main(["--capture-video", "--out", str(tmp_path / "pixels"), *TINY])
    assert not (tmp_path / "pixels").exists()


def test_evaluations_on_the_training_env_record_only_the_evaluation_episodes(tmp_path: Path,
                                                                             env_package: EnvPackage) -> None:
    """``--eval-on train`` (the authors' protocol): the training env is recorded, but only the
    evaluations' episodes (after every 2nd training episode of 50 steps: steps 100 and 200)."""
    pytest.importorskip("moviepy")
    common = ["--env", env_package.tiny, "--gym-packages", env_package.name, "--eval-on", "train",
              "--eval-every-episodes", "2", *TINY]
    err = _run(*common, "--capture-video", "--out", str(tmp_path / "video"))
    _run(*common, "--out", str(tmp_path / "plain"))
    assert "the training env between its episodes" in err
    videos = sorted((tmp_path / "video" / "videos").iterdir())
    assert [v.name for v in videos] == ["eval-step00000100.mp4", "eval-step00000200.mp4"]
    assert all(_episode_frames(v, 50) for v in videos)
    for log in ("eval.csv", "episodes.csv"):
        assert (tmp_path / "video" / log).read_text() == (tmp_path / "plain" / log).read_text(), log
