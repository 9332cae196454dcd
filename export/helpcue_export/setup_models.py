"""Run every export step the set-up command needs, skipping those already up to date."""

from __future__ import annotations

import logging

from helpcue_export import default_bundle, mediapipe_models


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    mediapipe_models.ensure_perception_models()
    default_bundle.ensure_default_bundle()


if __name__ == "__main__":
    main()
