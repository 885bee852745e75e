"""The trained stack as it runs on a robot: ONNX graphs and the JSON that wires them (``pake export``)."""
