"""The formation task: observations (:mod:`.observation`), reward terms and cost
(:mod:`.reward`), why episodes end (:mod:`.termination`) and actions (:mod:`.actions`).
Knows nothing of integrators or environments."""
