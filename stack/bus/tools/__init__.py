"""Command-line tools to watch and drive the bus: ``python -m stack.bus.tools.<tool>``.

monitor, echo, record, replay and video watch it; reset starts the arm node's next episode.

They import neither the simulator nor torch, so each starts in well under a second.
"""
