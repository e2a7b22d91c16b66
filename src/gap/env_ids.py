"""The environment ids, which scene holds each task, and the frame size: importable without
MuJoCo (a training node need not render)."""

# The current version of each scene: what `gap collect`, `gap eval`, `gap diagnose` and
# `gap reproduce` use unless a dataset or run names another.
ENV_IDS = {"blocks": "gap/Blocks-v2", "door": "gap/Door-v3"}
# Every registered version of each scene, oldest first; old datasets and runs keep theirs.
SCENE_VERSIONS = {
    "blocks": ("gap/Blocks-v0", "gap/Blocks-v1", "gap/Blocks-v2"),
    "door": ("gap/Door-v1", "gap/Door-v2", "gap/Door-v3"),
}
KNOWN_ENV_IDS = tuple(env_id for versions in SCENE_VERSIONS.values() for env_id in versions)
TASK_ENV = {1: "blocks", 2: "blocks", 3: "door", 4: "door"}
IMAGE_SIZE = 64  # rendered frames are IMAGE_SIZE x IMAGE_SIZE RGB


def scene_of(env_id: str) -> str | None:
    """The scene ("blocks" or "door") of a registered env id; None for an unknown one."""
    for scene, versions in SCENE_VERSIONS.items():
        if env_id in versions:
            return scene
    return None
