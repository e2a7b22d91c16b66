"""The environment ids, which scene holds each task, and the frame size: importable without
MuJoCo (a training node need not render)."""

ENV_IDS = {"blocks": "gap/Blocks-v0", "door": "gap/Door-v1"}
TASK_ENV = {1: "blocks", 2: "blocks", 3: "door", 4: "door"}
IMAGE_SIZE = 64  # rendered frames are IMAGE_SIZE x IMAGE_SIZE RGB
