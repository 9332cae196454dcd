"""Training and export for helpcue (needs the ``train`` extra: scikit-learn, skl2onnx, torch).

Nothing here is imported by the server at run time.
"""
