"""The learned signal controllers (MPLight, CoLight) in PyTorch.

``baselines`` says what each one observes, is rewarded with and how often it decides;
``models`` holds the networks; ``env`` the gymnasium-style environment over this project's
scenarios; ``dqn`` the training loop; ``checkpoint`` saving, checking and loading.
"""
