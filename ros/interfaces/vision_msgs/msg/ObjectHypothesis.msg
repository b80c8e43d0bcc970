# A class and its score (by convention in [0, 1]).
string class_id
float64 score
