"""Learning: torch datasets over generated data (:mod:`.data`), the U-Net (:mod:`.unet`),
Lookahead (:mod:`.lookahead`), training with resumable checkpoints (:mod:`.train`,
:mod:`.checkpoint`), and the learned recovery methods ``unet`` and ``gk-unet``
(:mod:`.recovery`), and rotation representations for pose heads (:mod:`.rotations`).
Everything here imports torch; nothing below this layer does.
"""
