"""The NLP layer of the solver layer: a generic multiple-shooting OCP (:mod:`.ocp`, its stage
functions in :mod:`.stage`, its derivatives in :mod:`.derivatives`, its KKT residuals and
merit terms in :mod:`.accuracy`), fast
stage-model building blocks (:mod:`.model`), the compile cache of generated C
(:mod:`.codegen`), and CasADi's NLP solvers as a registered backend family
(:mod:`.casadi_nlp`: ``casadi/ipopt``, ``casadi/fatrop``, ``casadi/sqpmethod+<qp>`` and
the real-time-iteration step). Like the rest of ``solvers``, it knows nothing of quadrotors."""
