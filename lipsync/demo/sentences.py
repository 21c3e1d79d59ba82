"""The fixed sentences of the demo corpus.

:data:`TRAINING` (30 sentences, about 2-3 s each at espeak-ng's default rate) together
cover all 39 ARPAbet phones as espeak-ng's en-us voice speaks them, most of them many
times; :data:`NOVEL` (5 sentences) are the utterances the demo run animates from text.
Every word is in the CMU dictionary that ships with pocketsphinx, so the aligner can
read the transcripts. Written for this project; the tests check both properties.
"""

#: Training sentences (the demo "actor" speaks these on video).
TRAINING = (
    "The quick brown fox jumps over the lazy dog",
    "She measured the beige garage with a yellow ruler",
    "A boy enjoyed the noisy toys in the shop",
    "Good books should be put in the wooden box",
    "Thank you for the thick chocolate cheese cake",
    "How about a loud shout from the mountain",
    "My father thought the weather was very cold",
    "Judge the huge orange jar by its usual size",
    "We sang a long song in the morning sun",
    "Five big sheep chewed the fresh green grass",
    "Please pass the map to the happy baby",
    "The vision of treasure made her voice shake",
    "Hold the hot mug with both hands",
    "Her bird was hurt in a storm last month",
    "Ivy likes to ride her white bike at night",
    "Under the bridge the water ran away",
    "Move the blue boot to the room upstairs",
    "Bring the king a ring of gold and silver",
    "Mother gave the thin dog a warm bath",
    "Check the church clock before you leave",
    "Fine vines grow on the stone fence",
    "Keep the pen and the paper in your pocket",
    "No one knew the name of the puzzle",
    "Coins and oil were found in the soil",
    "The cat sat on the mat by the door",
    "Wash your feet with warm water and soap",
    "Join us for lunch at the zoo on Thursday",
    "I will buy a pair of jeans this year",
    "Each evening the girl reads a short poem",
    "Look at the cook putting sugar in the pudding",
)

#: Novel utterances: text only, animated by the pipeline through TTS.
NOVEL = (
    "The puppy found a bone near the fountain",
    "Please have some pie with your coffee",
    "We will meet at the beach in June",
    "Who wants to share the pizza with me",
    "The moon was bright over the quiet village",
)
