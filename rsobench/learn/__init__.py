"""Learning: torch datasets over generated data (:mod:`.data`), the U-Net (:mod:`.unet`),
the pose network (:mod:`.resnet`), Lookahead (:mod:`.lookahead`), training with resumable
checkpoints (:mod:`.train`, :mod:`.checkpoint`), the base of trained benchmark methods
(:mod:`.trained`), the learned recovery methods ``unet`` and ``gk-unet``
(:mod:`.recovery`), the pose methods ``resnet18-svd`` and ``resnet50-svd`` (:mod:`.pose`),
and rotation representations for pose heads (:mod:`.rotations`). Imports run one way:
``checkpoint`` <- ``train`` <- ``trained`` <- ``recovery``, ``pose``.
Everything here imports torch; nothing below this layer does.
"""
