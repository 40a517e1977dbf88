"""node.smart: SMART, the paper's status-aware networking of parallel-communications sources (Sec. 3,
Algorithm 1): each source's send decision is a learned policy priced with an auxiliary cost m per
transmission (the Whittle-index decoupling of MDP-1 into eq. "c2go"), trained by DDPG per m on the
single-source problem, and each platoon's leader, its supervision node, adapts m online.

- `config`: SmartConfig, every hyper-parameter the paper leaves open.
- `policy`: a trained policy as plain arrays (one small MLP), its file format, and the bank of one
  policy per m that a source switches between; no torch at run time.
- `supervision`: Algorithm 1's auxiliary-cost adaptation at the supervision node.
- `env`: the decoupled single-source MDP as a gymnasium environment (training only).
- `train`: DDPG training per m with stable-baselines3 (training only; imports torch).
"""
from node.smart.config import SmartConfig
from node.smart.policy import Policy, PolicyBank
from node.smart.supervision import Supervisor

__all__ = ["SmartConfig", "Policy", "PolicyBank", "Supervisor"]
