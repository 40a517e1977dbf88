"""Track: the status estimate of one source that both ends keep, one millisecond at a time.

This is the recursion of the paper's eqs. for s-hat(t) (source) and s-hat'(t) (destination), Sec. 2:
the estimate is the last status both ends agree on (the anchor: a status carried by a status or
correction packet, with its timestamp) rolled forward slot by slot with `model.predict`, under the
model in force in each slot. The models form a short timeline of (from_ms, model) entries, because a
confirmed calibration switches the model at an agreed future ms (Sec. 2, "Issues and Solutions") and
a packet can arrive after that ms with a timestamp before it.

The source and the destination each hold one Track per source and apply the same events to it:
    anchor(t, status)         a status packet of time t (the source at once, the destination on arrival)
    anchor(t, status, model)  a correction packet: status and model of time t
    switch(from_ms, model)    a model from ms from_ms on (confirmed calibration, or unconfirmed one)
Anchoring or switching in the past replays the prediction from that point to the current ms through
the same `predict` calls in the same order, so two tracks that saw the same events hold bit-identical
estimates, whatever the latency with which the events reached them. This is the alignment requirement
s-hat(t) = s-hat'(t) of Sec. 2, "Issues and Solutions", made exact.
"""
from __future__ import annotations

from node.predictive.model import HOLD_MODEL, Model, Status, predict

_BEFORE_TIME = -(1 << 62)


class Track:
    """One source's estimate (paper eqs. s-hat / s-hat'): anchor + model timeline, advanced per ms."""

    __slots__ = ("k", "status", "anchor_ms", "anchor_status", "_models")

    def __init__(self) -> None:
        self.k: int | None = None  # the ms `status` is the estimate for
        self.status: Status | None = None  # None until the first anchor
        self.anchor_ms: int | None = None
        self.anchor_status: Status | None = None
        self._models: list[tuple[int, Model]] = [(_BEFORE_TIME, HOLD_MODEL)]  # ascending from_ms

    def model_at(self, ms: int) -> Model:
        """The model that predicts slot `ms` from slot ms - 1."""
        for from_ms, model in reversed(self._models):
            if from_ms <= ms:
                return model
        raise AssertionError("the timeline always starts before time")  # pragma: no cover

    @property
    def model(self) -> Model:
        """The model in force at the current ms."""
        return self.model_at(self.k if self.k is not None else _BEFORE_TIME)

    def advance(self, k: int) -> None:
        """Predict forward to ms k (eq. s-bar(t) = M_t(s-hat(t-1))); k must not be before the current ms."""
        if self.k is not None and k < self.k:
            raise ValueError(f"Track.advance: ms {k} is before the current ms {self.k}")
        if self.status is not None:
            models = self._models
            status, j = self.status, self.k
            if len(models) == 1:
                model = models[0][1]
                while j < k:
                    j += 1
                    status = predict(model, status)
            else:
                while j < k:
                    j += 1
                    status = predict(self.model_at(j), status)
            self.status = status
        self.k = k

    def anchor(self, t: int, status: Status, model: Model | None = None) -> bool:
        """Re-anchor at the status of ms t (and the model in force from t, for a correction); roll forward
        to the current ms. A status older than the anchor is stale and ignored: returns False."""
        if self.anchor_ms is not None and t < self.anchor_ms:
            return False
        if model is not None:
            # The correction's model replaces every entry up to t; later entries (a switch agreed for
            # a later ms) stay, as they do at the source.
            self._models = [(t, model)] + [entry for entry in self._models if entry[0] > t]
        now = t if self.k is None else max(self.k, t)
        self.anchor_ms, self.anchor_status = t, status
        self.status, self.k = status, t
        self.advance(now)
        self._prune()
        return True

    def switch(self, from_ms: int, model: Model) -> None:
        """Use `model` for the slots from_ms on; replays from the anchor if from_ms is already past."""
        self._models = [entry for entry in self._models if entry[0] != from_ms]
        self._models.append((from_ms, model))
        self._models.sort(key=lambda entry: entry[0])
        if self.k is not None and self.anchor_ms is not None and from_ms <= self.k:
            now = self.k
            self.status, self.k = self.anchor_status, self.anchor_ms
            self.advance(now)
        self._prune()

    def _prune(self) -> None:
        """Drop the entries no replay can need (all but the last one that starts at or before the anchor)."""
        if self.anchor_ms is None:
            return
        models = self._models
        first = 0
        for i, (from_ms, _) in enumerate(models):
            if from_ms <= self.anchor_ms:
                first = i
        if first:
            del models[:first]
