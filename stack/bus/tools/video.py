"""``python -m stack.bus.tools.video OUT``: save the camera stream as PNGs, a GIF or an MP4.

OUT ending in ``.gif`` or ``.mp4`` writes that file; any other OUT is a folder of
``frame_000000.png``, ... Frames come live from the bus or, with ``--mcap``, from a recording.
``--overlay`` writes the joint angles of the moment (from ``joint_states``) and the arm node's
last hold or episode event onto each frame; ``--scale`` enlarges small frames (84x84) for viewing.
A depth stream (``--key camera/depth``) is shown as a colour map.
"""

from __future__ import annotations

import json
import queue
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stack import cli
from stack.bus.exceptions import BusConfigError, MessageError
from stack.bus.keys import Keys
from stack.bus.messages import EVENT, IMAGE, JOINT_STATE, CameraImage
from stack.bus.tools.common import stop_on_signals, tool_node, tool_parser


def to_rgb(image: CameraImage) -> NDArray[np.uint8]:
    """A displayable (H, W, 3) uint8 picture of a colour, gray or depth frame."""
    import cv2

    data = image.data
    if data.dtype == np.uint8 and data.ndim == 3:
        return np.ascontiguousarray(data)
    if data.dtype == np.uint8:
        return np.repeat(data[:, :, None], 3, axis=2)
    low, high = float(data.min()), float(data.max())
    scaled = ((data - low) / (high - low if high > low else 1.0) * 255).astype(np.uint8)
    colored = cv2.cvtColor(cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    return np.asarray(colored, dtype=np.uint8)


def annotate(frame: NDArray[np.uint8], lines: Iterable[str]) -> NDArray[np.uint8]:
    """``frame`` with text lines drawn in its top-left corner."""
    import cv2

    out = frame.copy()
    scale = max(0.3, frame.shape[0] / 600)
    for i, text in enumerate(lines):
        y = int((i + 1) * 22 * scale * 1.2)
        cv2.putText(out, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class FrameSink:
    """Writes frames to a PNG folder, a GIF or an MP4 (chosen by the output's suffix)."""

    def __init__(self, out: Path, fps: float) -> None:
        self.out = out
        self.fps = fps
        self.kind = out.suffix.lower() if out.suffix.lower() in (".gif", ".mp4") else "png"
        self.frames = 0
        self._gif: list[Any] = []
        self._mp4: Any = None
        if self.kind == "png":
            out.mkdir(parents=True, exist_ok=True)
        else:
            out.parent.mkdir(parents=True, exist_ok=True)

    def add(self, frame: NDArray[np.uint8]) -> None:
        import cv2

        if self.kind == "png":
            cv2.imwrite(
                str(self.out / f"frame_{self.frames:06d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
            )
        elif self.kind == ".gif":
            from PIL import Image

            self._gif.append(Image.fromarray(frame))
        else:
            if self._mp4 is None:
                height, width = frame.shape[:2]
                self._mp4 = cv2.VideoWriter(
                    str(self.out), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, (width, height)
                )
                if not self._mp4.isOpened():
                    raise BusConfigError(
                        f"OpenCV cannot write {self.out}; write a .gif or a PNG folder instead"
                    )
            self._mp4.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        if self.kind == ".gif" and self._gif:
            self._gif[0].save(
                self.out, save_all=True, append_images=self._gif[1:], duration=int(1000 / self.fps), loop=0
            )
        if self._mp4 is not None:
            self._mp4.release()


def frames_from_mcap(path: Path, keys: Keys, key: str) -> Iterator[tuple[str, bytes]]:
    """(key, payload) of the image, joint state and event messages of a recording, in order."""
    from stack.bus.tools.replay import recorded

    wanted = {key, keys.joint_states, keys.events}
    for recorded_key, _log_time, payload in recorded(path):
        if recorded_key in wanted:
            yield recorded_key, payload


def main(argv: Sequence[str] | None = None) -> int:
    parser = tool_parser("video", __doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("out", type=Path, help="OUT.gif, OUT.mp4, or a folder for PNG frames")
    parser.add_argument("--key", default="camera/image", help="image key (default camera/image)")
    parser.add_argument("--mcap", type=Path, help="read the frames from this recording instead of the bus")
    parser.add_argument("--count", type=int, help="stop after this many frames")
    parser.add_argument("--duration", type=cli.positive_seconds, help="stop after this many seconds (live)")
    parser.add_argument("--fps", type=float, default=20.0, help="frame rate of a GIF or MP4")
    parser.add_argument("--scale", type=int, default=1, help="enlarge each frame by this integer factor")
    parser.add_argument("--overlay", action="store_true", help="draw joint angles and the last event")
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    node = tool_node("video", args)
    keys = node.keys
    key = keys.resolve(args.key)
    sink = FrameSink(args.out, args.fps)
    joints: list[str] = []
    last_event = ""
    skipped = 0

    def handle(sample_key: str, payload: bytes) -> None:
        nonlocal last_event, skipped
        try:
            if sample_key == keys.joint_states:
                state = JOINT_STATE.decode(payload)
                joints[:] = [
                    " ".join(f"{np.degrees(q):6.1f}" for q in state.positions),
                    f"grip {state.gripper:.2f}",
                ]
            elif sample_key == keys.events:
                event = EVENT.decode(payload)
                if event["event"] in ("hold", "resume", "episode_start", "episode_end", "estop"):
                    last_event = event["event"] + (f" {event['reason']}" if "reason" in event else "")
            else:
                frame = to_rgb(IMAGE.decode(payload))
                if args.scale > 1:
                    frame = np.repeat(np.repeat(frame, args.scale, axis=0), args.scale, axis=1)
                if args.overlay:
                    frame = annotate(frame, [*joints, last_event])
                sink.add(frame)
        except MessageError as error:
            skipped += 1
            node.log.warning("skipped a sample on %s: %s", sample_key, error)

    try:
        if args.mcap is not None:
            for sample_key, payload in frames_from_mcap(args.mcap, keys, key):
                if stop.is_set() or (args.count is not None and sink.frames >= args.count):
                    break
                handle(sample_key, payload)
        else:
            samples: queue.Queue[tuple[str, bytes]] = queue.Queue()
            for k in (key, keys.joint_states, keys.events) if args.overlay else (key,):
                node.session.declare_subscriber(
                    k, lambda s: samples.put((str(s.key_expr), s.payload.to_bytes()))
                )
            deadline = time.monotonic() + args.duration if args.duration is not None else float("inf")
            while not stop.is_set() and (args.count is None or sink.frames < args.count):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    handle(*samples.get(timeout=min(remaining, 0.2)))
                except queue.Empty:
                    continue
    except BusConfigError as error:
        print(f"video: {error}", file=sys.stderr)
        return 2
    finally:
        sink.close()
        node.close()
    if sink.frames == 0:  # nothing was written: say where the frames were looked for
        print(
            f"video: no frame arrived on {key}, so {args.out} was not written; check --connect and --key "
            "(python -m stack.bus.tools.monitor lists the keys with traffic)",
            file=sys.stderr,
        )
    out = str(args.out) if sink.frames else None
    print(json.dumps({"out": out, "frames": sink.frames, "skipped": skipped}), flush=True)
    return 0 if sink.frames else 1


if __name__ == "__main__":
    cli.run(main)
