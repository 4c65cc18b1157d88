"""cotrans controller: the paper's four-level adaptive one-side sliding mode controller.

The control law (everything in this package but the process, :mod:`controller.loop`) never imports
Zenoh, sockets or PyBullet. Its one implementation is :mod:`controller.law`, compiled with Numba
over explicit records (a model of constants, a data record of state); start from its readable
face, :class:`controller.core.CooperativeController`.
"""
