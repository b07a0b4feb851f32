"""bennunet_train: training of the Bennunet networks (PyTorch), ONNX export and int8
quantization for the Rust flight side (tract).

Ground tooling only: everything that flies is Rust. The flight side reads nothing but
`models/manifest.toml` and the ONNX files it lists (docs/models.md, "The bundle contract").
"""

__version__ = "0.1.0"
