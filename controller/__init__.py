"""cotrans controller: the paper's four-level adaptive one-side sliding mode controller.

The core (everything in this package but a future loop process) is plain numpy over explicit
state objects: it never imports Zenoh, sockets or PyBullet. Start from
:class:`controller.core.CooperativeController`.
"""
