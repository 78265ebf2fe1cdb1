"""Force terms, one module each: pmb (bonds), breakage and smooth_breakage (the bonds' two breakage
rules), contact, indenter; `term` is the interface they share.

Each term is a set of pure functions of the current configuration, its own state and the parameters
(`pdjax.terms.term.Term`); the integrator (`pdjax.integrator`) and the observers loop over the terms a
scene enables.  All fields are laid out coordinate-first: positions and forces are [3, N], bond arrays
[N, M] or [3, N, M].
"""
