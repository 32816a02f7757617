"""The bundled hands every bench runs, and the number of contacts each task asks of them
(K = 2 for the parallel gripper, 3 for the hands). Stdlib only: CLI help imports it."""

DEFAULT_HANDS = ("panda_hand", "kinova_kg3", "allegro", "m_allegro")
CONTACTS_PER_HAND = {"panda_hand": 2, "kinova_kg3": 3, "allegro": 3, "m_allegro": 3}
