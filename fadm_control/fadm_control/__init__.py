"""FADM control: the feedback law, the shared parameter loader and the controller node."""
