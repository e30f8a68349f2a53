"""Stage 1, the tube detector: the network and its run-time wrapper (:mod:`.model`),
its detections and box overlap without torch (:mod:`.boxes`), the
rendered frames with boxes (:mod:`.data`), training (:mod:`.train`) and COCO evaluation
(:mod:`.evaluate`).

Importing the package imports nothing else: torch comes with the modules that need it.
"""
