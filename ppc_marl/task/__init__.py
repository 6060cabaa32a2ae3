"""The formation task: what agents observe, earn and do, and why episodes end.

Observations (:mod:`.observation`), reward terms and cost (:mod:`.reward`), why episodes
end (:mod:`.termination`) and actions (:mod:`.actions`). Knows nothing of integrators or
environments.
"""
