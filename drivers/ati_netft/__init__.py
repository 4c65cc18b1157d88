"""ATI Net F/T and Ethernet Axia driver.

* :mod:`.rdt` — the pure RDT codec (requests, records, buffered datagrams, vectorised batches);
* :mod:`.status` — the status word as named flags;
* :mod:`.calibration` — counts per unit from ``/netftapi2.xml`` and the conversion to N, N·m;
* :mod:`.client` — the asyncio UDP client (retries, sequence accounting, stale restart, bias, tare).
"""
