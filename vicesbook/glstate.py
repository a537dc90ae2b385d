"""OpenGL state for rendering in subprocesses: the environment a process that renders agent
images is started with (Mesa's rasteriser threads), and whether this process has opened a GL
context (then it must not fork workers).

Light on purpose (only ``os``): the campaign's scheduler and the worker start-up read it without
importing MuJoCo.

* ``AGENT_RENDER_ENV`` / ``agent_render_environment``: the environment of a process that renders
  agent images for training (rollout workers, campaign items). Mesa's llvmpipe rasterises a frame
  in 64x64 tiles spread over ``LP_NUM_THREADS`` threads (default: one per core); the agent's
  48x48 frame is a single tile, so those threads only hand it back and forth. With both cores
  busy a wiping rollout gathers ~15 % more samples/s with the frame rasterised in the thread that
  renders (``LP_NUM_THREADS=0``), the images identical (``tests/test_rendering.py``). A value
  set by the user is kept. Mesa reads it when the process opens its first GL context.
* ``note_context`` / ``context_opened``: whether this process has opened a GL context through
  vicesbook. Without rasteriser threads (``LP_NUM_THREADS=0``) a process that rendered shows no
  driver thread, so :func:`vicesbook.rl.workers.parent_holds_render_state` asks this too before it
  lets worker processes fork.
"""

from __future__ import annotations

import os

AGENT_RENDER_ENV = {"LP_NUM_THREADS": "0"}
_context_opened = False


def agent_render_environment(environ=None) -> dict:
    """``environ`` (default ``os.environ``) with ``AGENT_RENDER_ENV`` added where unset."""
    out = dict(os.environ if environ is None else environ)
    for key, value in AGENT_RENDER_ENV.items():
        out.setdefault(key, value)
    return out


def note_context() -> None:
    """Record that this process opens (or has opened) a GL context."""
    global _context_opened
    _context_opened = True


def context_opened() -> bool:
    return _context_opened
