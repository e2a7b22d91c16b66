"""The environment ids and which scene holds each task: importable without MuJoCo."""

ENV_IDS = {"blocks": "gap/Blocks-v0", "door": "gap/Door-v1"}
TASK_ENV = {1: "blocks", 2: "blocks", 3: "door", 4: "door"}
