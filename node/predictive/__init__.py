"""node.predictive: the parallel communications layer (paper "Predictive Wireless Status Update",
Secs. 2 and 3), a pure functional core: no sockets, clock or files.

- `config`: PredictiveConfig (T_model, check interval, threshold delta, LMS window, confirmation
  timeout and repeats, T_correction, sensor noise, the alignment and repair switches).
- `model`: eq. "lms" (A = W S^+) and the one-step prediction [d, v](t) = A s(t-1), a held.
- `track`: the estimate recursion both ends run (eqs. s-hat, s-hat'), bit-identical by construction.
- `messages`: status, calibration, confirmation and correction packets as compact structs.
- `source`: the parallel transmitter at a follower: a status in, packets out, every 1 ms.
- `destination`: the parallel receiver at the leader: packets in, recovered statuses out, every 1 ms.
"""
from node.predictive.config import PredictiveConfig
from node.predictive.destination import Destination
from node.predictive.messages import (CalibrationPacket, ConfirmationPacket, CorrectionPacket, StatusPacket,
                                      decode, encode)
from node.predictive.model import HOLD_MODEL, estimate_model, predict
from node.predictive.source import Source
from node.predictive.track import Track

__all__ = ["PredictiveConfig", "Source", "Destination", "Track", "predict", "estimate_model", "HOLD_MODEL",
           "StatusPacket", "CalibrationPacket", "ConfirmationPacket", "CorrectionPacket", "encode", "decode"]
