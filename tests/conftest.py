import os

# depthai must never broadcast device discovery or phone home from a test.
os.environ["DEPTHAI_TELEMETRY"] = "0"
os.environ["DEPTHAI_PROTOCOL"] = "usb"

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Caches go to a temporary folder: tests never touch the user's cache or the read-only data folder."""
    os.environ["RETARGET_CACHE"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def ict(_private_cache):
    """The ICT-FaceKit source model from the sample data (RETARGET_DATA)."""
    from app.data import ict_dir
    from keyshapes.ict import load_ict

    return load_ict(ict_dir())


@pytest.fixture(scope="session")
def source(ict):
    """The ICT model prepared for transfer (skin surface, gradients of all key shapes)."""
    from keyshapes.pipeline import Source

    return Source(ict)


@pytest.fixture(scope="session")
def skin(ict):
    """The ICT skin as an avatar, with its own key shapes as the ground truth of self-transfer."""
    from keyshapes.variants import skin_avatar

    return skin_avatar(ict)
