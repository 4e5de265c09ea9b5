"""The policy node's generic part: camera images in, Cartesian commands out.

The policy is any object with ``__call__(image, depth) -> delta (3,) [m]`` and, optionally,
``reset()`` (called at each ``episode_start`` event, for example to clear a frame stack). Each
command carries the stamp of the image it was computed from, which the IK node uses to pair it
with the joint state of that moment. The policy sees each frame once, in stamp order, and only
frames of the current episode: a frame from before the episode's start is dropped, and one that
comes again (the lockstep arm republishes its state when no command answers it) gets the command
already computed for it, so that a frame stack holds what the training env's would.
``stack/policy/serve.py`` loads a checkpoint into such an object and calls :class:`PolicyNode`.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from stack.bus.messages import CARTESIAN, EVENT, IMAGE, CameraImage, CartesianCommand
from stack.bus.node import Node, Received
from stack.bus.session import BusConfig
from stack.bus.worker import WorkerNode


class Policy(Protocol):
    """What the policy node runs."""

    def __call__(self, image: CameraImage, depth: CameraImage | None) -> NDArray[np.float64]:
        """The TCP step (dx, dy, dz) [m] for this frame; ``depth`` is None unless the node asks for it."""


@dataclass(frozen=True)
class PolicyNodeConfig:
    """Options of the policy node."""

    name: str = "policy"
    """Node name (liveliness token)."""
    depth: bool = False
    """Also subscribe to the depth image and pass it (paired by stamp) to the policy."""
    frame_id: str = "world"
    """Frame of the published Cartesian command."""


class PolicyNode(WorkerNode[tuple[CameraImage, CameraImage | None]]):
    """Runs a policy on each newest camera frame and publishes its Cartesian command."""

    def __init__(
        self, policy: Policy, config: PolicyNodeConfig | None = None, bus: BusConfig | None = None
    ) -> None:
        self.config = config if config is not None else PolicyNodeConfig()
        super().__init__(Node(self.config.name, bus))
        self.policy = policy
        keys = self.node.keys
        self._out = self.node.publisher(keys.cmd_cartesian, CARTESIAN)
        self._pending_rgb: dict[float, CameraImage] = {}
        self._pending_depth: dict[float, CameraImage] = {}
        self._lock = threading.Lock()
        self._unpaired = 0
        self._warned = False
        self._reset_stamp: float | None = None
        self._episode_stamp: float | None = None
        self._last: CartesianCommand | None = None
        """The newest command sent, for its frame if it comes again."""
        self.node.subscribe(keys.camera_image, IMAGE, self._on_image)
        if self.config.depth:
            self.node.subscribe(keys.camera_depth, IMAGE, self._on_depth)
        self.node.subscribe(keys.events, EVENT, self._on_event)

    def _on_image(self, sample: Received[CameraImage]) -> None:
        if not self.config.depth:
            self.inbox.put((sample.value, None))
            return
        self._pair(sample.value, self._pending_rgb, self._pending_depth, rgb_first=True)

    def _on_depth(self, sample: Received[CameraImage]) -> None:
        self._pair(sample.value, self._pending_depth, self._pending_rgb, rgb_first=False)

    def _pair(
        self,
        image: CameraImage,
        mine: dict[float, CameraImage],
        other: dict[float, CameraImage],
        *,
        rgb_first: bool,
    ) -> None:
        with self._lock:
            match = other.pop(image.stamp, None)
            if match is None:
                mine[image.stamp] = image
                for stamp in [s for s in mine if s < image.stamp]:
                    del mine[stamp]
                self._unpaired += 1
                if self._unpaired == 20 and not self._warned:
                    self._warned = True
                    missing = "depth" if rgb_first else "colour"
                    self.log.warning(
                        "20 frames without a %s frame of the same stamp; the policy was trained on "
                        "colour and depth and needs both: start the simulator's arm node with --depth, "
                        "or, with a colour-only camera (stack.drivers.camera), serve a policy trained "
                        "without depth (--obs-mode gray4)",
                        missing,
                    )
                return
            self._unpaired = 0
        self.inbox.put((image, match) if rgb_first else (match, image))

    def _on_event(self, sample: Received[dict[str, Any]]) -> None:
        event = sample.value
        if event.get("event") == "episode_start" and isinstance(event.get("stamp"), float | int):
            self._episode_stamp = self._reset_stamp = float(event["stamp"])

    def process(self, item: tuple[CameraImage, CameraImage | None]) -> None:
        image, depth = item
        episode = self._episode_stamp
        if episode is not None and image.stamp < episode:
            self.log.info(
                "frame of %.3f s is from before the episode's start (%.3f s); not used", image.stamp, episode
            )
            return
        reset_stamp = self._reset_stamp
        if reset_stamp is not None and image.stamp >= reset_stamp:
            # The first frame of a new episode (the arm node announces it before the frame).
            self._reset_stamp = None
            self._last = None
            reset = getattr(self.policy, "reset", None)
            if callable(reset):
                reset()
        last = self._last
        if last is not None and image.stamp <= last.stamp:
            if image.stamp == last.stamp:  # republished: its command may have been lost
                self._out.put(last)
            return
        delta = np.asarray(self.policy(image, depth), dtype=np.float64)
        if delta.shape != (3,) or not all(map(math.isfinite, delta.tolist())):
            self.log.error("policy returned %s; no command sent", delta)
            return
        self._last = CartesianCommand(delta=delta, stamp=image.stamp, frame_id=self.config.frame_id)
        self._out.put(self._last)
