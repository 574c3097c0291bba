"""The speech stage (MVV-IN's auditory encoder): spoken command -> transcript -> target class.

The paper recognises speech with wav2letter++ and extracts the target noun with NLTK; here an
offline recogniser stands in (``shared/notes/offline-assets.md``). Parts:

- ``vocabulary``: the names people use for each target class and the command templates.
- ``audio``: WAV reading and checking (16 kHz mono, "no speech detected"), noise mixing.
- ``synth``: espeak-ng synthesis.
- ``asr``: recogniser registry (``whisper``, ``pocketsphinx``).
- ``extract``: text -> target class with NLTK and WordNet.
- ``embedding``: the GloVe target embedding shared by training and evaluation.
- ``corpus`` / ``evaluate``: the dataset and the ``speech`` stage's metrics.
"""
