"""Stage 2, the keypoint U-Net: its model at run time (:mod:`.model`), the network
(:mod:`.unet`), the keypoint representations (:mod:`.encodings`), the rendered crops
(:mod:`.data`), training (:mod:`.train`), evaluation (:mod:`.evaluate`) and the comparison
of several checkpoints (:mod:`.compare`).

Importing the package imports nothing else: torch comes with the modules that need it.
"""
