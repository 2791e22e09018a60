"""M2TD3: worst-case robust reinforcement learning under model misspecification."""

from m2td3 import scenarios  # registers the Gymnasium ids m2td3/<scenario>-v0
from m2td3.errors import M2TD3Error

__version__ = "0.1.0"
__all__ = ["M2TD3Error", "__version__", "scenarios"]
