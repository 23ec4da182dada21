"""Run an exported policy with onnxruntime alone (the onboard path: no torch).

``OnnxPolicy(path)`` loads ``model.onnx`` and its card, checks that the card's observation layout
is one this runtime produces and that the graph's input/output shapes agree with it, and maps a
raw observation (float32, ``layout.size``) to (v [m/s], w [rad/s]).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ugv_stack.errors import ModelError
from ugv_stack.policy.card import card_layout, check_layout, read_card, runtime_layout
from ugv_stack.policy.observation import ObservationLayout

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "td3_farm.onnx"


class OnnxPolicy:
    """A loaded policy; ``__call__(obs) -> (v, w)``; ``batch(obs (n, size)) -> (n, 2)``."""

    def __init__(
        self,
        path: str | Path = DEFAULT_MODEL,
        expected_layout: ObservationLayout | str | None = "runtime",
        threads: int = 1,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: model file not found")
        self.card = read_card(self.path)
        self.layout = card_layout(self.card, str(self.path))
        if expected_layout == "runtime":  # what the onboard runtime can produce
            expected_layout = runtime_layout(self.layout, str(self.path))
        if expected_layout is not None:
            check_layout(self.card, expected_layout, str(self.path))
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:  # noqa: BLE001 - onnxruntime raises several types for bad files
            first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
            raise ModelError(f"{self.path}: not a loadable ONNX model ({first})") from None
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(outputs) != 1:
            raise ModelError(f"{self.path}: expected one input and one output")
        shape = inputs[0].shape
        if len(shape) != 2 or (isinstance(shape[1], int) and shape[1] != self.layout.size):
            raise ModelError(
                f"{self.path}: graph input shape {shape} does not match the card's observation "
                f"size {self.layout.size}"
            )
        self.input_name = inputs[0].name
        self.output_name = outputs[0].name
        # One observation per control tick: bound once to preallocated buffers (onnxruntime's
        # I/O binding), about half the per-call cost of ``run`` at this size. Not for use from
        # several threads at once (the runtime calls it from its loop only).
        self._in = np.zeros((1, self.layout.size), dtype=np.float32)
        self._out = np.zeros((1, 2), dtype=np.float32)
        self._io = self.session.io_binding()
        self._io.bind_cpu_input(self.input_name, self._in)
        self._io.bind_output(self.output_name, "cpu", 0, np.float32, [1, 2], self._out.ctypes.data)

    def batch(self, obs: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, self.layout.size)
        return self.session.run([self.output_name], {self.input_name: x})[0]

    def __call__(self, obs: np.ndarray) -> tuple[float, float]:
        self._in[0] = np.asarray(obs, dtype=np.float32).reshape(self.layout.size)
        self.session.run_with_iobinding(self._io)
        return float(self._out[0, 0]), float(self._out[0, 1])
