"""Display names and the synthetic-data label, shared by tables, figures and reports."""

from __future__ import annotations

LABELS = {"dnn": "DNN", "lstm": "LSTM", "gru": "GRU", "bilstm": "BiLSTM", "bigru": "BiGRU",
          "lstm_gru": "LSTM+GRU", "bilstm_bigru": "BiLSTM+BiGRU", "basis": "Basis", "fsm": "FSM",
          "interp": "Interpolation"}


def label(name: str) -> str:
    """A model's or baseline's display name (DNN, LSTM+GRU, ...)."""
    return LABELS.get(name, name)


def synthetic_label(title: str, synthetic: bool) -> str:
    """Prefix a title so nothing made from the stand-in passes for the real data."""
    return f"SYNTHETIC DATA: {title}" if synthetic else title
