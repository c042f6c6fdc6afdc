"""Speech in: audio loading, features, voice activity, prosody and augmentation."""
