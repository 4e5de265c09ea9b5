"""Command-line tools to watch the bus: ``python -m stack.bus.tools.<monitor|echo|record|replay|video>``.

They import neither the simulator nor torch, so each starts in well under a second.
"""
