"""Display names and the synthetic-data label, shared by tables, figures and reports."""

from __future__ import annotations

LABELS = {"dnn": "DNN", "lstm": "LSTM", "gru": "GRU", "bilstm": "BiLSTM", "bigru": "BiGRU",
          "lstm_gru": "LSTM+GRU", "bilstm_bigru": "BiLSTM+BiGRU", "basis": "Basis", "fsm": "FSM",
          "interp": "Interpolation"}


def label(name: str) -> str:
    """A model's or baseline's display name (DNN, LSTM+GRU, ...)."""
    return LABELS.get(name, name)


def synthetic_label(title: str, synthetic) -> str:
    """Prefix a title so nothing made from the stand-in passes for the real data, and real data carry their data
    set's name (``synthetic``: a bool, or a ``common.runs.DataSource``, which carries the name)."""
    if synthetic:
        return f"SYNTHETIC DATA: {title}"
    dataset = getattr(synthetic, "dataset", "")
    return f"{dataset}: {title}" if dataset else title
