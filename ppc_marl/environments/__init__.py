"""The environments: PettingZoo, Gymnasium and batched forms of one compiled step.

The PettingZoo ParallelEnv and its AEC form (:mod:`.parallel`), the Gymnasium joint view
(:mod:`.joint`) and the batched env (:mod:`.batch`), all on one compiled step and
episode start (:mod:`.step`, driven by :mod:`.engine`).
"""
