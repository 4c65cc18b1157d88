"""The paper's §6 simulation study: a DC motor under one-side and conventional sliding mode control
(:mod:`.dc_motor`), and its figures (:mod:`.figures`)."""
