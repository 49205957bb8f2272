"""asgexport: torch checkpoint -> ONNX for the asgapp runtime and the C++ client."""
