"""The control law: the paper's four-level adaptive one-side SMC with pre-positioning and the safety
layer, compiled with Numba over explicit records. This is its one implementation.

Modules, bottom up, following the paper:

* :mod:`.records`: the model (constants), state (what carries between ticks), work (a tick's
  outputs and scratch) and status layouts, the phases and the stop codes;
* :mod:`.linalg`: small dense linear algebra;
* :mod:`.kinematics`: p = l(q), J, J_n (§2);
* :mod:`.constraints`: σ, σ̇, G of the guard, level 1 and level 2 (§3, §5);
* :mod:`.one_side`: φ, the adaptive switching gain, the rows in force (§2, eqs. (10), (18));
* :mod:`.stack`: the priority solver and the admission blocks (§4);
* :mod:`.limits`: the safety layer's limits and the stop ramp;
* :mod:`.preposition`: the move into the allowed region (§3.4);
* :mod:`.tick`: one tick, every phase (§7);
* :mod:`.model`: the model record from a configuration, the state and work records and their resets;
* :mod:`.jit`: how the law is compiled and cached.

:class:`controller.core.CooperativeController` is the readable face of it: it builds the records,
calls :func:`.tick.tick` and puts what happened in words. The paper's pseudo-code and a numpy
statement of the same law are test oracles (``tests/support/oracle/``).
"""
