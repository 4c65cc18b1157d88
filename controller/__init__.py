"""cotrans controller: the paper's four-level adaptive one-side sliding mode controller.

The control law (everything in this package but the process, :mod:`controller.loop`) never imports
Zenoh, sockets or PyBullet: numpy over explicit state objects, and a compiled engaged tick
(:mod:`controller.kernel`). Start from :class:`controller.core.CooperativeController`.
"""
