"""Replaying a recording in the viewer: the timeline GUI (:class:`ReplayController`), serving a
recording until Ctrl-C (:func:`serve_recording`, :func:`serve_until_interrupted`) and the
standalone HTML export (:func:`export_html`)."""

from __future__ import annotations

import contextlib
import io
import threading
import time
from pathlib import Path

import numpy as np

from testbed.data.recording_reader import EpisodeRecording
from testbed.viz.viewer import EpisodeViewer, ViewerConfig

__all__ = ["ReplayController", "serve_recording", "serve_until_interrupted", "export_html"]


class ReplayController:
    """Timeline GUI over a recording: play/pause, speed, a step slider, step back/forward, loop.

    It feeds ``viewer.update(recording.frame(step))``; playback runs in a background thread at
    ``speed`` times real time (one step per ``recording.dt / speed`` seconds).
    """

    def __init__(self, server, viewer: EpisodeViewer, recording: EpisodeRecording, speed: float = 1.0,
                 autoplay: bool = False):
        self.server, self.viewer, self.recording = server, viewer, recording
        self.step = 0
        self.playing = False
        self._stop = threading.Event()
        gui = server.gui
        last = max(recording.num_steps - 1, 0)
        with gui.add_folder("Playback", order=10):
            self._play = gui.add_button("Play")
            self._back = gui.add_button("Step back")
            self._forward = gui.add_button("Step forward")
            self._timeline = gui.add_slider("Step", 0, max(last, 1), 1, 0, disabled=last == 0)
            self._speed = gui.add_slider("Speed [x real time]", 0.25, 8.0, 0.25, speed)
            self._loop = gui.add_checkbox("Loop", True)
        self._play.on_click(lambda _e: self.pause() if self.playing else self.play())
        self._back.on_click(lambda _e: self.seek(self.step - 1))
        self._forward.on_click(lambda _e: self.seek(self.step + 1))
        self._timeline.on_update(lambda _e: self._from_slider())
        viewer.set_outcome(recording.outcome)
        self.seek(0)
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()
        if autoplay:
            self.play()

    def seek(self, step: int) -> None:
        """Show ``step`` (clipped to the recording)."""
        step = int(np.clip(step, 0, max(self.recording.num_steps - 1, 0)))
        if self.recording.num_steps == 0:
            return
        if step != self.step + 1:
            trail = self.viewer.options.trail_steps
            self.viewer.seed_history(self.recording.frame(s) for s in range(max(step - trail, 0), step))
        self.step = step
        self.viewer.update(self.recording.frame(step))
        if self._timeline.value != step:
            self._timeline.value = step

    def _from_slider(self) -> None:
        if int(self._timeline.value) != self.step:
            self.seek(int(self._timeline.value))

    def play(self) -> None:
        self.playing = True
        self._play.label = "Pause"

    def pause(self) -> None:
        self.playing = False
        self._play.label = "Play"

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.playing:
                time.sleep(0.05)
                continue
            t0 = time.perf_counter()
            if self.step + 1 >= self.recording.num_steps:
                if self._loop.value:
                    self.seek(0)
                else:
                    self.pause()
                    continue
            else:
                self.seek(self.step + 1)
            wait = self.recording.dt / max(float(self._speed.value), 1e-3) - (time.perf_counter() - t0)
            self._stop.wait(max(wait, 0.0))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def _server(host: str, port: int, verbose: bool = True):
    """A viser server; ``verbose=False`` also hides the banner that viser prints unconditionally."""
    import viser

    from testbed.inputs import check_listen_host

    check_listen_host(host)  # viser's server thread gives up on a foreign address and never says so
    if verbose:
        return viser.ViserServer(host=host, port=port)
    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=port, verbose=False)


def _stop(server) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def serve_until_interrupted(server, replay) -> None:
    """Keep a served replay alive until Ctrl-C, then stop its playback and the server."""
    import time

    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        replay.close()
        server.stop()


def serve_recording(recording: EpisodeRecording, host: str = "127.0.0.1", port: int = 8080,
                    options: ViewerConfig | None = None, autoplay: bool = True, speed: float = 1.0,
                    verbose: bool = True):
    """Start a viser server replaying ``recording``; returns (server, viewer, replay controller)."""
    server = _server(host, port, verbose)
    viewer = EpisodeViewer(server, recording.scene, robot=recording.robot, options=options,
                           example_past_steps=recording.example_past_steps)
    replay = ReplayController(server, viewer, recording, speed=speed, autoplay=autoplay)
    return server, viewer, replay


def export_html(recording: EpisodeRecording, path, options: ViewerConfig | None = None,
                speed: float = 1.0) -> Path:
    """Write a standalone HTML file that plays ``recording`` in a browser without Python.

    The scene and every frame's updates go through viser's scene serializer (timed by ``dt /
    speed``) and are embedded, compressed, into viser's client page. Size grows with the number of
    steps, pedestrians and drawn prediction modes (lower ``options.max_modes`` for long episodes).
    """
    path = Path(path)
    server = _server("127.0.0.1", 0, verbose=False)
    try:
        viewer = EpisodeViewer(server, recording.scene, robot=recording.robot, options=options,
                               example_past_steps=recording.example_past_steps, gui=False)
        serializer = server.get_scene_serializer()
        for step in range(recording.num_steps):
            viewer.update(recording.frame(step))
            serializer.insert_sleep(recording.dt / speed)
        html = serializer.as_html()
    finally:
        _stop(server)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path
