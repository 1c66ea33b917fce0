"""The torch LSTM of Fig. 11 (training only) and its export to torch-free weights.

Sequence input layer → one ``nn.LSTM`` layer (hidden size H) → ``nn.Linear(H, 1)`` → regression
output per time step. The numpy twin is :func:`companion.predictor.inference.lstm_forward`.
This is one of the only modules that imports torch (with ``train.py``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from companion.predictor.weights_io import PredictorMeta, PredictorWeights

__all__ = ["DisturbanceLSTM", "export_weights", "model_from_weights"]


class DisturbanceLSTM(nn.Module):
    """LSTM regression network: (B, T, input_size) → (B, T).

    input_size: int ≥ 1 — features per step (1: the mass encoding ``m / capacity``).
    hidden_size: int ≥ 1 — LSTM cells' hidden/cell state size.
    """

    def __init__(self, *, input_size: int = 1, hidden_size: int = 32) -> None:
        super().__init__()
        self.lstm = nn.LSTM(input_size=input_size, hidden_size=hidden_size, batch_first=True)
        self.fc = nn.Linear(hidden_size, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Per-step regression output (before the output scale)."""
        hs, _ = self.lstm(x)
        out: torch.Tensor = self.fc(hs).squeeze(-1)
        return out


def _np(t: torch.Tensor) -> npt.NDArray[np.float64]:
    return np.asarray(t.detach().cpu().numpy(), dtype=np.float64)


def export_weights(model: DisturbanceLSTM, meta: PredictorMeta) -> PredictorWeights:
    """Copy the torch parameters (gate order i, f, g, o) into :class:`PredictorWeights`."""
    lstm = model.lstm
    weights = PredictorWeights(
        weight_ih=_np(lstm.get_parameter("weight_ih_l0")),
        weight_hh=_np(lstm.get_parameter("weight_hh_l0")),
        bias_ih=_np(lstm.get_parameter("bias_ih_l0")),
        bias_hh=_np(lstm.get_parameter("bias_hh_l0")),
        fc_weight=_np(model.fc.weight),
        fc_bias=_np(model.fc.bias),
        meta=meta,
    )
    weights.validate()
    return weights


def model_from_weights(weights: PredictorWeights) -> DisturbanceLSTM:
    """Build a float32 torch model holding ``weights`` (for parity checks and fine-tuning)."""
    model = DisturbanceLSTM(
        input_size=int(weights.weight_ih.shape[1]), hidden_size=weights.hidden_size
    )
    with torch.no_grad():
        model.lstm.get_parameter("weight_ih_l0").copy_(torch.from_numpy(weights.weight_ih))
        model.lstm.get_parameter("weight_hh_l0").copy_(torch.from_numpy(weights.weight_hh))
        model.lstm.get_parameter("bias_ih_l0").copy_(torch.from_numpy(weights.bias_ih))
        model.lstm.get_parameter("bias_hh_l0").copy_(torch.from_numpy(weights.bias_hh))
        model.fc.weight.copy_(torch.from_numpy(weights.fc_weight))
        model.fc.bias.copy_(torch.from_numpy(weights.fc_bias))
    return model
