"""OST-Sim's models (planned): the OST model (sensor denoising encoder, mapping-parameter
estimator, vision-positioning projection, prediction decoder), baselines and the paper's
metrics, trained on simgen datasets. Not implemented yet."""
